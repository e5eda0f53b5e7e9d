#!/usr/bin/env bash
# The whole test suite: the Rust tests (release mode), then the Python package built
# into a virtual environment (.venv, made on first use; maturin, pytest and numpy from
# the package registry) and its pytest suite, which checks it against the CLI built by
# the Rust tests.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --release --all-targets
python=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$python" -m venv .venv
fi
# maturin's build hook runs the `maturin` program: the environment's must be found first.
export PATH="$PWD/.venv/bin:$PATH"
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet "maturin>=1.9.4,<2" "pytest>=7" "numpy>=1.21"
# The same build as `pip install ./python`, with the maturin just installed.
.venv/bin/python -m pip install --quiet --no-build-isolation --force-reinstall --no-deps ./python
# Run from the repository root, with the installed package (not python/trajbench).
.venv/bin/pytest -q -p no:cacheprovider python/tests
