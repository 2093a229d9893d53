#!/usr/bin/env bash
# The project's whole test: formatting, lints, and the test suite with optimisation.
# Run from anywhere: bash ci/test.sh
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== toolchain"
rustup component add rustfmt clippy >/dev/null 2>&1 || true
cargo --version

echo "== cargo fmt --check"
cargo fmt --all -- --check

echo "== cargo clippy -- -D warnings"
cargo clippy --release --all-targets -- -D warnings

echo "== cargo test --release"
cargo test --release
