#!/usr/bin/env bash
# The test command of README.md: Rust tests (release build, navd and replay processes
# included, the fuzz properties at their CI size), the flight build without the ground
# feature, the soak and fault script (tests/soak.sh), the benches' compilation, a
# verified sample of every data set, the training package's tests (which drive the Rust
# binary end to end), and the aarch64 flight build under qemu-user (cross/qemu-user-smoke.sh;
# BENNUNET_SKIP_CROSS=1 skips it).
set -euo pipefail
cd "$(dirname "$0")"

cargo test --release
cargo check --release --no-default-features --lib --bin navd
# navd's soak and faults, CI-sized (600 frames, 5 systemd-style stops; docs/navd.md has the long run)
tests/soak.sh
cargo bench --no-run

rm -rf target/ci-datasets
cargo run --release -- dataset config/datasets config/trajectories --count 24 --test-count 4 --shape procedural --out target/ci-datasets --preview
cargo run --release -- dataset config/datasets config/trajectories --count 24 --test-count 4 --shape procedural --out target/ci-datasets --verify
# every other body's sets through its own project config (docs/retarget.md)
for body in config/bodies/*/; do
    cargo run --release -- --config "${body}bennunet.toml" dataset "${body}datasets" --count 24 --test-count 4 --shape procedural --out "target/ci-datasets/$(basename "$body")" --preview
    cargo run --release -- --config "${body}bennunet.toml" dataset "${body}datasets" --count 24 --test-count 4 --shape procedural --out "target/ci-datasets/$(basename "$body")" --verify
done

venv="$(training/setup_venv.sh)"
(cd training && BENNUNET_BIN="$PWD/../target/release/bennunet" PYTHONPATH=. "$venv/bin/python" -m pytest -q)

if [[ -z "${BENNUNET_SKIP_CROSS:-}" ]]; then
    cross/qemu-user-smoke.sh
fi
