#!/usr/bin/env bash
# The build steps of the aarch64 flight image, shared by cross/build-image.sh (tarball)
# and Dockerfile.aarch64 (container image): cross-compile navd (flight build, no ground
# feature) and the bennunet tool (replay bench) with the flight profile, and lay out OUT/opt/bennunet/{bin,config,models,frames}.
# Usage: cross/build-steps.sh OUT [PROFILE]
set -euo pipefail
out=${1:?usage: cross/build-steps.sh OUT [PROFILE]}
profile=${2:-flight}
cd "$(dirname "$0")/.."
target=aarch64-unknown-linux-gnu
root="$out/opt/bennunet"
rm -rf "$root"
mkdir -p "$root/bin" "$root/config" "$root/frames"
# navd flies without the ground feature (no data sets, eval or PNG I/O of frames in it;
# the renderer and refiner of the refinement lane are); it is
# copied before the ground tool's build relinks the library with that feature.
cargo build --locked --profile "$profile" --target $target --no-default-features --bin navd
cp target/$target/$profile/navd "$root/bin/"
cargo build --locked --profile "$profile" --target $target --bin bennunet
cp target/$target/$profile/bennunet "$root/bin/"
aarch64-linux-gnu-strip "$root/bin/navd" "$root/bin/bennunet"
cp config/navd.toml config/navd.service config/bennunet.toml "$root/config/"
# the flown bundles, manifests and int8 files (float twins stay on the ground): bundle 7
# (models) and every bundle config/navd.toml names (its `models` and each camera's), read
# from the config so that a camera added there is in the image
mkdir -p "$root/models"
cp models/manifest.toml models/*.onnx "$root/models/"
flown=$(sed -n 's/^models = "\(models\/[^"]*\)".*/\1/p' config/navd.toml | sort -u)
[[ -n $flown ]] || { echo "build-steps: config/navd.toml names no bundle under models/" >&2; exit 1; }
for b in $flown; do
    [[ -f $b/manifest.toml ]] || { echo "build-steps: config/navd.toml names $b, which has no manifest.toml" >&2; exit 1; }
    mkdir -p "$root/$b"
    cp "$b"/manifest.toml "$b"/*.onnx "$root/$b/"
done
cp -r cross/frames/. "$root/frames/"
# the shift net's float twin, when the bundle has it here, for the int8-vs-float timing of
# cross/qemu-system-bench.sh (not flown)
if [[ -f models/float/shift.onnx ]]; then mkdir -p "$root/bench" && cp models/float/shift.onnx "$root/bench/shift.float.onnx"; fi
echo "image tree: $root ($(du -sh "$root" | cut -f1))"
