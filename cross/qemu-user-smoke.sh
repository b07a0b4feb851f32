#!/usr/bin/env bash
# CI's ARM64 check: cross-compiles the flight build for aarch64, runs the flight unit
# tests under qemu-user (-cpu cortex-a72, the cargo runner of .cargo/config.toml) and a
# short replay (24 frames of cross/frames) with navd and the replay bench both running
# as aarch64 binaries under qemu-user; every frame must be answered.
# (qemu-user shows tract the host's /proc/cpuinfo, so its kernel choice and timings are
# not the flight figures: those come from cross/qemu-system-bench.sh.)
set -euo pipefail
cd "$(dirname "$0")/.."
cross/setup.sh
T=aarch64-unknown-linux-gnu
PROFILE=${PROFILE:-release}
cargo test --profile "$PROFILE" --target $T --no-default-features --lib
# navd as it flies (no ground feature), kept aside before the ground tool relinks the lib
A=target/$T/$PROFILE
cargo build --profile "$PROFILE" --target $T --no-default-features --bin navd
mkdir -p "$A/flight" && cp "$A/navd" "$A/flight/navd"
cargo build --profile "$PROFILE" --target $T --bin bennunet
Q=(qemu-aarch64 -cpu cortex-a72 -L /usr/aarch64-linux-gnu)
tmp=$(mktemp -d)
tag="ci-$$"
cat > "$tmp/navd.toml" <<TOML
models = "$PWD/models/trunk"
telemetry = "$tmp/telemetry.bin"
heartbeat_ms = 200
log_level = "warn"
node_name = "navd-$tag"
[services]
frames = "bennunet-ci/$tag/frames"
frame_ready = "bennunet-ci/$tag/frame-ready"
poses = "bennunet-ci/$tag/poses"
pose_ready = "bennunet-ci/$tag/pose-ready"
health = "bennunet-ci/$tag/health"
TOML
"${Q[@]}" $A/flight/navd --config "$tmp/navd.toml" &
navd=$!
trap 'kill $navd 2>/dev/null || true' EXIT
"${Q[@]}" $A/bennunet replay --frames cross/frames --limit 24 --navd-config "$tmp/navd.toml" --models models/trunk --timeout-ms 120000 --out "$tmp/replay" 2>/dev/null
kill -TERM $navd
wait $navd
answered=$(python3 -c "import json,sys; print(json.load(open('$tmp/replay/summary.json'))['answered'])")
[[ "$answered" == 24 ]] || { echo "aarch64 replay: $answered of 24 frames answered"; exit 1; }
"${Q[@]}" $A/bennunet telemetry "$tmp/telemetry.bin" | head -3
echo "aarch64 (qemu-user): flight unit tests passed, 24 of 24 frames answered"
