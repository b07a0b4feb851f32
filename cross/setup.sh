#!/usr/bin/env bash
# Installs what the aarch64 cross build and its emulation need on a Debian 12 x86-64
# machine: the rustup target, Debian's cross gcc and libc, and qemu-user /
# qemu-system-arm 10.x from bookworm-backports (7.2 from bookworm conflicts with
# qemu-utils 10 and is ~1.5x slower for int8). `--no-qemu` skips qemu (image builds);
# `--system` adds qemu-system-arm and cpio (cross/qemu-system-bench.sh).
set -euo pipefail
qemu=1
system=0
[[ "${1:-}" == "--no-qemu" ]] && qemu=0
[[ "${1:-}" == "--system" ]] && system=1
SUDO=""; [[ $(id -u) -ne 0 ]] && SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
need=()
command -v aarch64-linux-gnu-gcc >/dev/null || need+=(gcc-aarch64-linux-gnu libc6-dev-arm64-cross)
((system)) && ! command -v cpio >/dev/null && need+=(cpio)
if ((${#need[@]})); then
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi
pkgs=()
((qemu)) && ! { command -v qemu-aarch64 >/dev/null && qemu-aarch64 --version | grep -q "version 1[0-9]"; } && pkgs+=(qemu-user)
((system)) && ! { command -v qemu-system-aarch64 >/dev/null && qemu-system-aarch64 --version | grep -q "version 1[0-9]"; } && pkgs+=(qemu-system-arm)
if ((${#pkgs[@]})); then
    if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
        echo "deb http://deb.debian.org/debian bookworm-backports main" | $SUDO tee /etc/apt/sources.list.d/bookworm-backports.list >/dev/null
    fi
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq -t bookworm-backports "${pkgs[@]}" >/dev/null
fi
rustup target list --installed | grep -q aarch64-unknown-linux-gnu || rustup target add aarch64-unknown-linux-gnu
aarch64-linux-gnu-gcc --version | head -1
((qemu)) && qemu-aarch64 --version | head -1
exit 0
