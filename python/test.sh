#!/usr/bin/env bash
# The Python package's tests: builds btfgpu's Python bindings into a virtual environment
# and runs pytest on python/tests. Run from anywhere; extra arguments go to pytest.
#
#   BTFGPU_PYTHON_VENV  the venv (default: target/python-venv under the repository root,
#                       reused when it already has what the tests need)
#   CARGO_TARGET_DIR    cargo's target folder (default: the root's target/, so that the
#                       extension reuses the dependencies `cargo test` compiled)
#
# The venv gets maturin, numpy (< 2, as btf-extractor's build needs), pytest, matplotlib
# (the example's test) and
# btf-extractor 1.7.0 (the public DFMF reader, for the interop test), built the way
# tests/interop.rs builds target/interop-venv. The extension is built with the dev
# profile (`maturin develop`): the root's profiles make its dependencies the optimised
# ones `cargo test` already built. Every step that fails stops the script non-zero; the
# tests do not skip when the package cannot be built or imported.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"

export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp/xdg-runtime-$(id -u)}"
mkdir -p "$XDG_RUNTIME_DIR" && chmod 700 "$XDG_RUNTIME_DIR"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$root/target}"

venv="${BTFGPU_PYTHON_VENV:-$root/target/python-venv}"
py="$venv/bin/python"
ready() {
    [ -x "$py" ] && [ -x "$venv/bin/maturin" ] &&
        "$py" -c 'import numpy, pytest, btf_extractor, matplotlib' >/dev/null 2>&1
}
if ! ready; then
    echo "python/test.sh: making the venv $venv" >&2
    rm -rf "$venv"
    python3 -m venv "$venv"
    "$py" -m pip install -q "numpy<2" "cython==0.29.37" setuptools wheel poetry-core \
        "maturin>=1.5,<2" pytest matplotlib
    "$py" -m pip install -q --no-build-isolation "btf-extractor==1.7.0"
fi

# The command line, for the tests that compare with it: BTFGPU_CLI when set
# (scripts/test.sh passes the one `cargo test` built), else built here (after `cargo
# test` that rebuilds btfgpu: a plain build's features differ from the test build's).
if [ -z "${BTFGPU_CLI:-}" ]; then
    cargo build --bin btfgpu
    export BTFGPU_CLI="$CARGO_TARGET_DIR/debug/btfgpu"
fi
[ -x "$BTFGPU_CLI" ] || { echo "python/test.sh: no btfgpu command line at $BTFGPU_CLI" >&2; exit 1; }
export BTFGPU_CLI

# Build and install the package (the extension and btfgpu/) into the venv.
(
    cd python
    VIRTUAL_ENV="$venv" PATH="$venv/bin:$PATH" "$venv/bin/maturin" develop
) || { echo "python/test.sh: building the Python package failed" >&2; exit 1; }
"$py" -c 'import btfgpu, sys; print("btfgpu", btfgpu.__version__, "from", btfgpu.__file__, file=sys.stderr)'

cd "$root/python"
exec "$py" -m pytest tests -q "$@"
