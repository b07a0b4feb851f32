#!/usr/bin/env bash
# Issue "Accuracy": the trunk bundle from nothing on one machine with a CUDA GPU (about
# 16 cores): renders experiment 13's data set, trains its per-sector-heads arm (on the
# GPU when torch sees one, else on the CPU: hours), and exports the bundle (the shift net
# of models/, the trunk, the sector head and 32 position heads, int8) into OUT. Every
# step resumes: the data set is kept when complete, the arm from its checkpoint.
#
#   training/gpu_suite.sh OUT [ARM]      ARM: a slug of config/experiments/e13_sector_heads.toml
#                                        (default heads_overlap10_e24)
#   ROOT=data/gpu (default) holds the data set and the runs.
# Then: target/release/bennunet eval --models OUT --data <held-out set> --precision int8
set -euo pipefail
out="${1:?usage: training/gpu_suite.sh OUT [ARM]}"
arm="${2:-heads_overlap10_e24}"
here="$(cd "$(dirname "$0")/.." && pwd)"
cd "$here"
root="${ROOT:-data/gpu}"
config=config/experiments/e13_sector_heads.toml
log() { echo "$(date -u +%H:%M:%S) gpu_suite: $*"; }
[ -x target/release/bennunet ] || { log "building bennunet"; cargo build --release --bin bennunet; }
training/setup_venv.sh >/dev/null
training/py -c 'import torch; print("torch", torch.__version__, "cuda" if torch.cuda.is_available() else "cpu only: this will take hours")'
set_dir="$root/datasets/e13_nu_centred"
if ! grep -qs '"status": "complete"' "$set_dir/manifest.json"; then
    log "rendering $set_dir (41,000 frames)"
    target/release/bennunet dataset config/datasets/sr_rr_br.toml --set name=e13_nu_centred --set seed=1301 --set 'augment.roll_deg=[-2, 2]' \
        --count 40000 --test-count 1000 --out "$root/datasets"
fi
log "training arm $arm (log: $root/e13_sector_heads/log.txt)"
training/py -m bennunet_train levers "$config" --root "$root" --only "$arm"
log "exporting into $out"
training/py -m bennunet_train export-trunk "$config" --arm "$arm" --root "$root" --base models --out "$out"
log "done: $out"
