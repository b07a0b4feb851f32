#!/usr/bin/env bash
# The aarch64 flight image as a tarball: target/bennunet-aarch64.tar.gz (opt/bennunet/
# with bin/navd, bin/bennunet, config/, models/, frames/). Same steps as
# Dockerfile.aarch64 (cross/build-steps.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
cross/setup.sh --no-qemu
out=target/bennunet-image
cross/build-steps.sh "$out" "${PROFILE:-flight}"
tar -C "$out" -czf target/bennunet-aarch64.tar.gz opt
ls -la target/bennunet-aarch64.tar.gz
