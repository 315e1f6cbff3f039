#!/usr/bin/env bash
# For the short windows when a machine with a real GPU and Vulkan is lent (about 8
# minutes): builds in release, runs the GPU-vs-CPU tests on the hardware adapter, tunes
# the multiply kernels (the winner is cached per adapter and driver), and writes the
# benchmark as JSON. Everything it measures lands in $OUT (default: gpu-check-out/):
#   vulkaninfo.txt   the adapter as Vulkan sees it (when vulkaninfo is installed)
#   tests.txt        cargo test --release --test gpu (the kernels against the CPU)
#   tune.json        btfgpu bench tune --json (every candidate kernel's GFLOP/s)
#   bench-all.json   btfgpu bench all --json (default sizes)
#   bench-paper.json btfgpu bench reconstruct --texels 256 --rank 512 --json
#   bench-matmul.json btfgpu bench matmul --texels 256 --rank 512 --json
#   kernels.json     the tuner's cache
# Usage: scripts/gpu-check.sh [OUT]
set -uo pipefail
cd "$(dirname "$0")/.."
out="${1:-${OUT:-gpu-check-out}}"
mkdir -p "$out"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp/xdg-runtime-$(id -u)}"
mkdir -p "$XDG_RUNTIME_DIR" && chmod 700 "$XDG_RUNTIME_DIR"
# The tuner's cache for this run only (so the result is the tuner's, not an old one).
export BTFGPU_CACHE_DIR="$out/cache"
start=$(date +%s)
step() { echo "== $* ($(( $(date +%s) - start )) s)"; }

step "adapter"
if command -v vulkaninfo >/dev/null; then
    vulkaninfo --summary >"$out/vulkaninfo.txt" 2>&1 || true
    grep -E "deviceName|driverName|apiVersion" "$out/vulkaninfo.txt" | head -6
fi

step "build (release)"
cargo build --release --bin btfgpu --tests 2>&1 | tail -2 || exit 1
bin=target/release/btfgpu

step "GPU tests against the CPU reference"
timeout 180 cargo test --release --test gpu 2>&1 | tee "$out/tests.txt" | grep -E "^test |test result" || true

step "tune the multiply kernels"
timeout 60 "$bin" bench tune --json >"$out/tune.json" || echo "tune failed"
cat "$out/tune.json"

step "bench all"
timeout 150 "$bin" bench all --json --work "$out/work" >"$out/bench-all.json" || echo "bench all failed"

step "bench at the paper's scale"
timeout 120 "$bin" bench reconstruct --texels 256 --rank 512 --runs 2 --json --work "$out/work" \
    >"$out/bench-paper.json" || echo "bench reconstruct failed"
timeout 60 "$bin" bench matmul --texels 256 --rank 512 --json --work "$out/work" \
    >"$out/bench-matmul.json" || echo "bench matmul failed"
cp "$BTFGPU_CACHE_DIR/kernels.json" "$out/" 2>/dev/null || true
rm -rf "$out/work"
step "done"
