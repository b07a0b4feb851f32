#!/usr/bin/env bash
# Issue "Coverage": the whole chain for another body, from its config directory
# (docs/retarget.md). BODY holds bennunet.toml (the project config: [body], [shapes],
# [albedo]), navd.toml, datasets/shift.toml and datasets/centred.toml (the two training
# sets), suite_shift.toml (the shift net), trunk.toml and trunk_flight.toml (the trunk
# recipe of Bennu's bundle 10: experiment 13, then experiment 15's flight centres).
# Every step resumes (complete data sets and trained arms are kept, a stage is redone
# when what it was made from is newer); each stage's output is written beside and moved
# into place when whole, so an interruption leaves no half bundle. The log
# ($ROOT/retarget.log) says where it is. About 1 hour on 2 cores (the x86-64 VM).
#
#   training/retarget.sh BODY OUT      e.g. training/retarget.sh config/bodies/ryugu models/ryugu
#   (BODY and OUT relative to the repository root)
#   ROOT (default data/bodies/<dir name of BODY>) holds the data sets and the runs; the
#   flight centres go where trunk_flight.toml's flight_shift says.
#   SHIFT_FROM=BUNDLE keeps that bundle's shift net instead of training one (step 2
#   skipped): for Ryugu Bennu's flown one, `SHIFT_FROM=models`, finds the centre of Ryugu's
#   centred frames to 7.0 px where the one trained on Ryugu's 32,000 frames errs by 13.3
#   (docs/retarget.md).
# Then: target/release/bennunet --config BODY/bennunet.toml eval --models OUT --data <held-out set> --precision int8
set -euo pipefail
body="${1:?usage: training/retarget.sh BODY OUT}"
out="${2:?usage: training/retarget.sh BODY OUT}"
cd "$(dirname "$0")/.."
body="${body%/}"
name="$(basename "$body")"
root="${ROOT:-data/bodies/$name}"
for f in bennunet.toml navd.toml datasets/shift.toml datasets/centred.toml suite_shift.toml trunk.toml trunk_flight.toml; do
    [ -f "$body/$f" ] || { echo "retarget: $body/$f is missing (docs/retarget.md lists a body directory's files)" >&2; exit 2; }
done
mkdir -p "$root"
exec > >(tee -a "$root/retarget.log") 2>&1
log() { echo "$(date -u +%H:%M:%S) retarget $name: $*"; }
key() { sed -n "s/^$1 = \"\(.*\)\".*/\1/p" "$2" | head -1; }
# (a no-op when the binary is current; an older one would render at another radius)
cargo build --release --bin bennunet
training/setup_venv.sh >/dev/null
b=(target/release/bennunet --config "$body/bennunet.toml")
centred="$(key name "$body/datasets/centred.toml")"
flight="$(key flight_shift "$body/trunk_flight.toml")"
exp1="$(key name "$body/trunk.toml")"; slug1="$(key slug "$body/trunk.toml")"
slug2="$(key slug "$body/trunk_flight.toml")"
[ -n "$centred" ] && [ -n "$flight" ] && [ -n "$exp1" ] && [ -n "$slug1" ] && [ -n "$slug2" ] \
    || { echo "retarget: a name, slug or trunk_flight.toml's flight_shift not found in $body" >&2; exit 2; }

log "1/6 data sets into $root/datasets"
for s in shift centred; do "${b[@]}" dataset "$body/datasets/$s.toml" --out "$root/datasets" --resume; done

if [ -n "${SHIFT_FROM:-}" ]; then
    shift_base="${SHIFT_FROM%/}"
    [ -f "$shift_base/manifest.toml" ] || { echo "retarget: SHIFT_FROM=$shift_base has no manifest.toml" >&2; exit 2; }
    log "2/6 the shift net of $shift_base (SHIFT_FROM; none trained)"
else
    shift_base="$root/shift_bundle"
    log "2/6 the shift net (suite $body/suite_shift.toml) into $shift_base"
    training/py -m bennunet_train train-suite "$body/suite_shift.toml" --data "$root/datasets" --runs "$root/training" --bundle "$shift_base"
fi

log "3/6 the trunk on label centres (arm $slug1; log $root/$exp1/log.txt)"
training/py -m bennunet_train levers "$body/trunk.toml" --root "$root" --only "$slug1"
# (redone when the arm or the shift net is newer, or the shift net comes from elsewhere)
if [ ! "$root/stage1/manifest.toml" -nt "$root/$exp1/$slug1/best.pt" ] || [ "$shift_base/manifest.toml" -nt "$root/stage1/manifest.toml" ] \
    || [ "$(cat "$root/stage1/shift_from.txt" 2>/dev/null)" != "$shift_base" ]; then
    rm -rf "$root/stage1.tmp"
    training/py -m bennunet_train export-trunk "$body/trunk.toml" --arm "$slug1" --root "$root" --base "$shift_base" --out "$root/stage1.tmp"
    echo "$shift_base" > "$root/stage1.tmp/shift_from.txt"
    rm -rf "$root/stage1" && mv "$root/stage1.tmp" "$root/stage1"
fi

log "4/6 the flight shift net's centre of every $centred frame (through $root/stage1) into $flight"
for sp in train val test; do
    d="$flight/$centred/$sp"
    if [ ! "$d/eval.csv" -nt "$root/stage1/manifest.toml" ]; then
        rm -rf "$d.tmp"
        "${b[@]}" eval --models "$root/stage1" --data "$root/datasets/$centred" --split "$sp" --precision int8 --out "$d.tmp" >/dev/null
        rm -rf "$d" && mv "$d.tmp" "$d"
    fi
done

exp2="$(key name "$body/trunk_flight.toml")"
log "5/6 the trunk fine-tuned on the flight centres (arm $slug2)"
# an arm trained on older centres is trained again
if [ -f "$root/$exp2/$slug2/result.json" ] && [ "$flight/$centred/train/eval.csv" -nt "$root/$exp2/$slug2/result.json" ]; then
    log "  $root/$exp2/$slug2 is older than the centres: moved to $root/$exp2/$slug2.old"
    rm -rf "$root/$exp2/$slug2.old" && mv "$root/$exp2/$slug2" "$root/$exp2/$slug2.old"
fi
training/py -m bennunet_train levers "$body/trunk_flight.toml" --root "$root" --only "$slug2"

log "6/6 export into $out"
rm -rf "$out.tmp"
training/py -m bennunet_train export-trunk "$body/trunk_flight.toml" --arm "$slug2" --root "$root" --base "$shift_base" --out "$out.tmp"
rm -rf "$out.old"; if [ -d "$out" ]; then mv "$out" "$out.old"; fi
mv "$out.tmp" "$out" && rm -rf "$out.old"
log "done: $out"
