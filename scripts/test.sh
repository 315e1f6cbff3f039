#!/usr/bin/env bash
# The whole test suite on a fresh machine (the README's test command; CI's .ci/run calls
# it too). It first makes sure what the tests need is present:
#   - a Vulkan driver for the GPU tests (Mesa lavapipe, Debian `mesa-vulkan-drivers`),
#   - python3 with venv and a C++ compiler for the btf-extractor interop test,
#   - xvfb (xvfb-run) for the viewer example's test (tests/viewer.rs),
# installing them through apt when it can (as root, or with password-less sudo) and saying
# exactly what to install when it cannot. Then it checks that the library does not pull in
# the CLI's crates, runs `cargo test`, then the Python package's tests (python/test.sh),
# whose build is the library's without the `cli` feature.
# Extra arguments go to `cargo test`.
set -euo pipefail
cd "$(dirname "$0")/.."

# Harmless XDG_RUNTIME_DIR warnings of other wgpu backends probing.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp/xdg-runtime-$(id -u)}"
mkdir -p "$XDG_RUNTIME_DIR" && chmod 700 "$XDG_RUNTIME_DIR"

need=()
have_vulkan_icd() {
    local d
    for d in /usr/share/vulkan/icd.d /etc/vulkan/icd.d /usr/local/share/vulkan/icd.d; do
        compgen -G "$d/*.json" >/dev/null && return 0
    done
    [ -n "${VK_ICD_FILENAMES:-}${VK_DRIVER_FILES:-}" ] && return 0
    return 1
}
have_vulkan_icd || need+=(mesa-vulkan-drivers)
python3 -c 'import venv, ensurepip' >/dev/null 2>&1 || need+=(python3-venv)
command -v g++ >/dev/null 2>&1 || need+=(g++)
command -v xvfb-run >/dev/null 2>&1 || need+=(xvfb)

if [ ${#need[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        apt_get=(apt-get)
    elif command -v sudo >/dev/null && sudo -n true 2>/dev/null && command -v apt-get >/dev/null; then
        apt_get=(sudo apt-get)
    else
        echo "scripts/test.sh: the tests need: ${need[*]}" >&2
        echo "  on Debian/Ubuntu: sudo apt-get install -y ${need[*]}" >&2
        echo "  (mesa-vulkan-drivers gives a CPU Vulkan driver, lavapipe, for the GPU tests;" >&2
        echo "   python3-venv and g++ build btf-extractor for the interop test;" >&2
        echo "   xvfb gives the viewer test a display)" >&2
        exit 1
    fi
    echo "scripts/test.sh: installing ${need[*]}" >&2
    export DEBIAN_FRONTEND=noninteractive
    "${apt_get[@]}" update -q
    "${apt_get[@]}" install -y -q "${need[@]}"
fi

# The library without the CLI's crates: what a viewer depending on btfgpu with
# `default-features = false` gets. Its dependency tree is checked here; that it compiles
# so is checked by the Python package's build below, which takes btfgpu exactly that way
# (python/Cargo.toml) and reuses the dependencies `cargo test` compiled (a `cargo check
# --no-default-features` of its own re-checks every dependency: 4 minutes on 2 cores).
if cargo tree -e normal --no-default-features --prefix none | grep -E '^(clap|anyhow|indicatif|ctrlc) ' >&2; then
    echo "scripts/test.sh: the library pulls in CLI crates without the cli feature (above)" >&2
    exit 1
fi

cargo test "$@"

# The Python package (python/): a venv in target/python-venv (reused), the extension
# built by maturin against the dependencies `cargo test` just compiled (the same
# features and profiles: python/INTEGRATION.md), then pytest on python/tests. The
# command line it compares with is the one `cargo test` built.
BTFGPU_CLI="${CARGO_TARGET_DIR:-$PWD/target}/debug/btfgpu" python/test.sh
