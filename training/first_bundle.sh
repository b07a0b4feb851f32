#!/usr/bin/env bash
# The first complete bundle in models/: reduced data sets (6,000 global images, 1,500
# sequences, 1,000 images per sector) and 8 epochs per net, on the SPOv54 49k model with
# albedo, MapCam 224 px, nets at 112 px. Every step resumes where it stopped; logs go to
# data/first_bundle.log. About 45 minutes on a 2-core machine; the same command runs on a
# CUDA machine.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p data
exec > >(tee -a data/first_bundle.log) 2>&1
b=target/release/bennunet
cargo build --release
$b dataset config/datasets/sr_rr_br_o10_se_ng.toml config/datasets/sr_rr_br.toml --count 6000 --test-count 500 --resume
$b dataset config/datasets/sequence.toml --count 1500 --test-count 200 --resume
$b dataset config/datasets/regional.toml --count 1000 --test-count 100 --resume
training/py -m bennunet_train train-suite config/training/suite.toml \
    --data data/datasets --runs data/training --bundle models --epochs 8
