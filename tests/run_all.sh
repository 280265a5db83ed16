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
cargo check --release -p dtp-params
# `cargo install` as a user would, reusing this build (tests/installed_binary.rs).
cargo install --quiet --path components/cli --root target/dtp-install --target-dir target --force
# The Python tests beside the Rust crates' own tests (unit, property,
# in-process and virtual-time tests, and `dtp-bench --quick`, which times
# nothing it asserts); then the system tests (tests/: real processes, most
# on the wall clock) with the machine to themselves.
cargo test --release --workspace --exclude dtp-system-tests --no-run
# pytest exits 5 when it collects nothing; that is a failure here too.
.venv/bin/python -m pytest -q tests/python &
python_tests=$!
rust_rc=0
cargo test --release --workspace --exclude dtp-system-tests --no-fail-fast || rust_rc=$?
python_rc=0
wait "$python_tests" || python_rc=$?
cargo test --release -p dtp-system-tests --no-fail-fast
if [ "$rust_rc" -ne 0 ] || [ "$python_rc" -ne 0 ]; then
  echo "run_all: the crates' tests exited $rust_rc, the Python tests $python_rc" >&2
  exit 1
fi
