#!/usr/bin/env bash
# Runs every test of dtp: formatting and lints, the Rust workspace (unit,
# property, peer-machine, closed-loop and zenoh tests, the installed binary
# outside the repository) and the Python tests (Pinocchio cross-checks,
# Python simulator). Installs what it needs: Python packages into ./.venv,
# the dtp binary into target/dtp-install, and nftables (Debian) if missing.
set -euo pipefail
cd "$(dirname "$0")/.."

# Python side: a local virtualenv with pinned packages.
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tests/python/requirements.txt

# nftables for the network-fault tests (tests/net_faults.rs: loss and
# partitions between network namespaces), from Debian's packages.
if ! command -v nft >/dev/null 2>&1; then
  apt-get install -y -q nftables >/dev/null 2>&1 || { apt-get update -q >/dev/null && apt-get install -y -q nftables >/dev/null; }
fi

cargo fmt --all -- --check
cargo build --release --workspace --bins
cargo clippy --release --workspace --all-targets -- -D warnings
# dtp-params as a deployed peer links it: without its `files` feature
# (JSON parameter files only; the workspace build always has the feature).
cargo check --release -p dtp-params --no-default-features
# `cargo install` as a user would, reusing this build (tests/installed_binary.rs).
cargo install --quiet --path components/cli --root target/dtp-install --target-dir target --force
cargo test --release --workspace --no-fail-fast

# pytest exits 5 when it collects nothing; that is a failure here too.
.venv/bin/python -m pytest -q tests/python
