#!/usr/bin/env bash
# The test command of README.md: Rust tests (release build, navd and replay processes
# included), the flight build without the ground feature, the benches' compilation, a
# verified sample of every data set, the training package's tests (which drive the Rust
# binary end to end), and the aarch64 flight build under qemu-user (cross/qemu-user-smoke.sh;
# BENNUNET_SKIP_CROSS=1 skips it).
set -euo pipefail
cd "$(dirname "$0")"

cargo test --release
cargo check --release --no-default-features --lib --bin navd
cargo bench --no-run

rm -rf target/ci-datasets
cargo run --release -- dataset config/datasets --count 24 --test-count 4 --shape procedural --out target/ci-datasets --preview
cargo run --release -- dataset config/datasets --count 24 --test-count 4 --shape procedural --out target/ci-datasets --verify

venv="$(training/setup_venv.sh)"
(cd training && BENNUNET_BIN="$PWD/../target/release/bennunet" PYTHONPATH=. "$venv/bin/python" -m pytest -q)

if [[ -z "${BENNUNET_SKIP_CROSS:-}" ]]; then
    cross/qemu-user-smoke.sh
fi
