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

# The URI of the first enabled apt source whose suite is bookworm, in one-line
# (sources.list) or deb822 (*.sources) form; empty when there is none.
bookworm_uri() {
    local f
    for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
        [[ -f "$f" ]] || continue
        awk '$1 == "deb" { i = 2; if ($i ~ /^\[/) { while ($i !~ /\]$/) i++; i++ } if ($(i + 1) == "bookworm") { print $i; exit } }' "$f"
    done | head -1 | grep . && return
    for f in /etc/apt/sources.list.d/*.sources; do
        [[ -f "$f" ]] || continue
        # one stanza per blank-line-separated paragraph: its URIs when Suites names bookworm
        awk 'BEGIN { RS = ""; FS = "\n" } {
                uri = ""; ok = 0; deb = 0
                for (k = 1; k <= NF; k++) {
                    if ($k ~ /^URIs:/) { split($k, a, " "); uri = a[2] }
                    if ($k ~ /^Suites:/) { n = split($k, s, " "); for (m = 2; m <= n; m++) if (s[m] == "bookworm") ok = 1 }
                    if ($k ~ /^Types:.*(^|[ ])deb([ ]|$)/) deb = 1
                    if ($k ~ /^Enabled: *no/) ok = 0
                }
                if (ok && deb && uri != "") { print uri; exit }
            }' "$f"
    done | head -1
}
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
        # The backports entry reuses the archive this machine already uses for bookworm
        # (no mirror host is named here): the URI of its first bookworm source.
        uri="$(bookworm_uri)"
        if [[ -z "$uri" ]]; then
            echo "cross/setup.sh: no apt source for bookworm found in /etc/apt/sources.list or /etc/apt/sources.list.d/; add one (or a bookworm-backports entry) and rerun" >&2
            exit 1
        fi
        echo "deb $uri bookworm-backports main" | $SUDO tee /etc/apt/sources.list.d/bookworm-backports.list >/dev/null
    fi
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq -t bookworm-backports "${pkgs[@]}" >/dev/null
fi
rustup target list --installed | grep -q aarch64-unknown-linux-gnu || rustup target add aarch64-unknown-linux-gnu
aarch64-linux-gnu-gcc --version | head -1
((qemu)) && qemu-aarch64 --version | head -1
exit 0
