#!/usr/bin/env bash
# The test command of README.md: Rust tests (release build), the flight build without the
# ground feature, the benches' compilation, a verified sample of every data set, and the
# training package's tests (which drive the Rust binary end to end).
set -euo pipefail
cd "$(dirname "$0")"

cargo test --release
cargo check --release --no-default-features --lib
cargo bench --no-run

rm -rf target/ci-datasets
cargo run --release -- dataset config/datasets --count 24 --test-count 4 --shape procedural --out target/ci-datasets --preview
cargo run --release -- dataset config/datasets --count 24 --test-count 4 --shape procedural --out target/ci-datasets --verify

venv="$(training/setup_venv.sh)"
(cd training && BENNUNET_BIN="$PWD/../target/release/bennunet" PYTHONPATH=. "$venv/bin/python" -m pytest -q)
