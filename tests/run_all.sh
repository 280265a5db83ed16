#!/usr/bin/env bash
# Runs every test of dtp: the Rust workspace (unit, property, closed-loop and
# zenoh tests) and the Python tests (Pinocchio cross-checks, Python simulator).
# Installs what it needs: Python packages into ./.venv, nothing global.
set -euo pipefail
cd "$(dirname "$0")/.."

# Python side: a local virtualenv with pinned packages.
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tests/python/requirements.txt

cargo build --release --workspace --bins
cargo test --release --workspace --no-fail-fast

# pytest exits 5 when it collects nothing; that is a failure here too.
.venv/bin/python -m pytest -q tests/python
