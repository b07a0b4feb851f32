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

log "2/6 the shift net (suite $body/suite_shift.toml) into $root/shift_bundle"
training/py -m bennunet_train train-suite "$body/suite_shift.toml" --data "$root/datasets" --runs "$root/training" --bundle "$root/shift_bundle"

log "3/6 the trunk on label centres (arm $slug1; log $root/$exp1/log.txt)"
training/py -m bennunet_train levers "$body/trunk.toml" --root "$root" --only "$slug1"
if [ ! "$root/stage1/manifest.toml" -nt "$root/$exp1/$slug1/best.pt" ] || [ "$root/shift_bundle/manifest.toml" -nt "$root/stage1/manifest.toml" ]; then
    rm -rf "$root/stage1.tmp"
    training/py -m bennunet_train export-trunk "$body/trunk.toml" --arm "$slug1" --root "$root" --base "$root/shift_bundle" --out "$root/stage1.tmp"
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

log "5/6 the trunk fine-tuned on the flight centres (arm $slug2)"
training/py -m bennunet_train levers "$body/trunk_flight.toml" --root "$root" --only "$slug2"

log "6/6 export into $out"
rm -rf "$out.tmp"
training/py -m bennunet_train export-trunk "$body/trunk_flight.toml" --arm "$slug2" --root "$root" --base "$root/shift_bundle" --out "$out.tmp"
rm -rf "$out.old"; if [ -d "$out" ]; then mv "$out" "$out.old"; fi
mv "$out.tmp" "$out" && rm -rf "$out.old"
log "done: $out"
