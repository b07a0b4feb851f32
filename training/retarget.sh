#!/usr/bin/env bash
# Issue "Coverage": the whole chain for another body, from its config directory
# (docs/retarget.md). BODY holds bennunet.toml (the project config: [body], [shapes],
# [albedo]), navd.toml, datasets/shift.toml and datasets/centred.toml (the two training
# sets), suite_shift.toml (the shift net), trunk.toml and trunk_flight.toml (the trunk
# recipe of Bennu's bundle 10: experiment 13, then experiment 15's flight centres).
# Every step resumes (complete data sets and trained arms are kept); the log says where
# it is. About 1 hour on 2 cores (the x86-64 development VM).
#
#   training/retarget.sh BODY OUT      e.g. training/retarget.sh config/bodies/ryugu models/ryugu
#   ROOT (default data/bodies/<dir name of BODY>) holds the data sets and the runs.
# Then: target/release/bennunet --config BODY/bennunet.toml eval --models OUT --data <held-out set> --precision int8
set -euo pipefail
body="${1:?usage: training/retarget.sh BODY OUT}"
out="${2:?usage: training/retarget.sh BODY OUT}"
cd "$(dirname "$0")/.."
name="$(basename "$body")"
root="${ROOT:-data/bodies/$name}"
for f in bennunet.toml navd.toml datasets/shift.toml datasets/centred.toml suite_shift.toml trunk.toml trunk_flight.toml; do
    [ -f "$body/$f" ] || { echo "retarget: $body/$f is missing (docs/retarget.md lists a body directory's files)" >&2; exit 2; }
done
mkdir -p "$root"
exec > >(tee -a "$root/retarget.log") 2>&1
log() { echo "$(date -u +%H:%M:%S) retarget $name: $*"; }
b="target/release/bennunet --config $body/bennunet.toml"
[ -x target/release/bennunet ] || { log "building bennunet"; cargo build --release --bin bennunet; }
training/setup_venv.sh >/dev/null
centred="$(sed -n 's/^name = "\(.*\)".*/\1/p' "$body/datasets/centred.toml" | head -1)"
shift_set="$(sed -n 's/^name = "\(.*\)".*/\1/p' "$body/datasets/shift.toml" | head -1)"
flight="$(sed -n 's/^flight_shift = "\(.*\)".*/\1/p' "$body/trunk_flight.toml" | head -1)"
[ -n "$centred" ] && [ -n "$shift_set" ] && [ -n "$flight" ] || { echo "retarget: a data-set name or trunk_flight.toml's flight_shift not found" >&2; exit 2; }
complete() { grep -qs '"status": "complete"' "$1/manifest.json"; }

log "1/6 data sets ($shift_set, $centred) into $root/datasets"
for s in shift centred; do $b dataset "$body/datasets/$s.toml" --out "$root/datasets" --resume; done

log "2/6 the shift net (suite $body/suite_shift.toml) into $root/shift_bundle"
training/py -m bennunet_train train-suite "$body/suite_shift.toml" --data "$root/datasets" --runs "$root/training" --bundle "$root/shift_bundle"

slug1="$(sed -n 's/^slug = "\(.*\)".*/\1/p' "$body/trunk.toml" | head -1)"
log "3/6 the trunk on label centres (arm $slug1; log $root/$(sed -n 's/^name = "\(.*\)".*/\1/p' "$body/trunk.toml")/log.txt)"
training/py -m bennunet_train levers "$body/trunk.toml" --root "$root" --only "$slug1"
[ -f "$root/stage1/manifest.toml" ] || training/py -m bennunet_train export-trunk "$body/trunk.toml" --arm "$slug1" --root "$root" --base "$root/shift_bundle" --out "$root/stage1"

log "4/6 the flight shift net's centre of every $centred frame (through $root/stage1) into $flight"
for sp in train val test; do
    if [ ! -f "$flight/$centred/$sp/eval.csv" ]; then
        $b eval --models "$root/stage1" --data "$root/datasets/$centred" --split "$sp" --precision int8 --out "$flight/$centred/$sp" >/dev/null
    fi
done

slug2="$(sed -n 's/^slug = "\(.*\)".*/\1/p' "$body/trunk_flight.toml" | head -1)"
log "5/6 the trunk fine-tuned on the flight centres (arm $slug2)"
training/py -m bennunet_train levers "$body/trunk_flight.toml" --root "$root" --only "$slug2"

log "6/6 export into $out"
training/py -m bennunet_train export-trunk "$body/trunk_flight.toml" --arm "$slug2" --root "$root" --base "$root/shift_bundle" --out "$out"
log "done: $out"
