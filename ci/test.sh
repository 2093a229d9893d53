#!/usr/bin/env bash
# The project's whole test: formatting, lints, the test suite with optimisation, the quick study
# end to end, and its outputs opened with Python (polars and pandas) and, exported, with VTK.
# Run from anywhere: bash ci/test.sh
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== toolchain"
rustup component add rustfmt clippy >/dev/null 2>&1 || true
cargo --version

echo "== Python packages for the output checks (polars, pandas, pyarrow, vtk), first so that a"
echo "   failed install costs seconds, not the build"
venv=target/ci-venv
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check polars pandas pyarrow vtk
"$venv/bin/python" -c 'import vtk, polars; print("VTK", vtk.vtkVersion.GetVTKVersion(), "polars", polars.__version__)'

echo "== cargo fmt --check"
cargo fmt --all -- --check

echo "== cargo clippy -- -D warnings"
cargo clippy --release --all-targets -- -D warnings

echo "== cargo test --release"
cargo test --release

echo "== study run studies/quick.json (from scratch)"
rm -rf target/ci-quick
start=$(date +%s)
# The binary `cargo test --release` built (a `cargo run` would resolve dependency features
# without the dev-dependencies and rebuild half of arrow).
study=target/release/study
"$study" run studies/quick.json --output target/ci-quick --progress lines
echo "quick study: $(( $(date +%s) - start )) s wall"
"$study" status studies/quick.json --output target/ci-quick

echo "== Python check of the outputs (polars, pandas)"
"$venv/bin/python" ci/check_outputs.py target/ci-quick

echo "== study export --format vtk, read back with the VTK library (ci/check_vtk.py)"
"$study" export studies/quick.json --study-output target/ci-quick --format vtk
# A tiny study that records history frames (output.frames_every).
rm -rf target/ci-frames
"$study" run ci/studies/frames-test.json --output target/ci-frames --progress quiet
"$study" export ci/studies/frames-test.json --study-output target/ci-frames --format vtk
"$venv/bin/python" ci/check_vtk.py target/ci-quick target/ci-frames

echo "== study slurm on a single-node Slurm (ci/slurm-test.sh; skipped where Slurm cannot run)"
set +e
bash ci/slurm-test.sh
rc=$?
set -e
if [[ $rc == 77 ]]; then
    echo "(the Slurm integration test was SKIPPED, not passed)"
elif [[ $rc != 0 ]]; then
    echo "ci/slurm-test.sh failed (exit $rc)"
    exit "$rc"
fi
