#!/usr/bin/env bash
# The acceptance benchmark on an emulated dual-core ARM64 machine: boots
# qemu-system-aarch64 -M virt -cpu cortex-a72 -smp 2 (Debian's arm64 kernel, a busybox
# initramfs holding the flight image, tmpfs on /dev/shm and /tmp, no network), runs navd
# and the replay bench inside the guest on the committed sample (cross/frames) and
# prints frames/s, latency p50/p99/max, deadline misses and navd's CPU use:
#   1. lockstep (each frame waits for its pose): the loop's full speed;
#   2. 1,000 frames at 12 frames/s (the sample 17 times over): deadline misses;
# for config/navd.toml as committed, then with the roll nets (roll_source = "nets"), then
# with every net on one thread (lanes = 1).
# Usage: cross/qemu-system-bench.sh [--frames N] [--rate HZ]; output in target/qemu-system/.
set -euo pipefail
cd "$(dirname "$0")/.."
RATE=12; REPEAT=17
while [[ $# -gt 0 ]]; do
    case $1 in
        --rate) RATE=$2; shift 2 ;;
        --repeat) REPEAT=$2; shift 2 ;;
        *) echo "unknown argument $1"; exit 2 ;;
    esac
done
cross/setup.sh --system
work=target/qemu-system
mkdir -p "$work/debs"
# Debian's arm64 kernel and a static busybox (downloaded once, kept in target/).
if ! dpkg --print-foreign-architectures | grep -q arm64; then dpkg --add-architecture arm64 && apt-get update -qq; fi
(cd "$work/debs" && { ls busybox-static_*arm64.deb >/dev/null 2>&1 || apt-get download -qq busybox-static:arm64; } \
    && { ls linux-image-*arm64*.deb >/dev/null 2>&1 || apt-get download -qq "$(apt-cache depends linux-image-arm64:arm64 | awk '/Depends: linux-image-[0-9]/{print $2}')"; }) 2>&1 | grep -v "unsandboxed" || true
rm -rf "$work/x" && mkdir -p "$work/x"
for d in "$work"/debs/*.deb; do dpkg-deb -x "$d" "$work/x"; done
kernel=$(ls "$work"/x/boot/vmlinuz-* | head -1)
# Always rebuilt (incremental): a stale image would time an old bundle or binary.
cross/build-steps.sh target/bennunet-image flight
# initramfs: busybox, the aarch64 glibc, the image
rd=$work/initramfs
rm -rf "$rd" && mkdir -p "$rd"/{bin,lib,proc,sys,dev,tmp,opt}
cp "$work/x/bin/busybox" "$rd/bin/"
for l in ld-linux-aarch64.so.1 libc.so.6 libm.so.6 libgcc_s.so.1; do cp -L /usr/aarch64-linux-gnu/lib/$l "$rd/lib/"; done
cp -r target/bennunet-image/opt/bennunet "$rd/opt/"
cat > "$rd/init" <<INIT
#!/bin/busybox sh
/bin/busybox --install -s /bin
mount -t proc proc /proc; mount -t sysfs sys /sys; mount -t devtmpfs dev /dev
mkdir -p /dev/shm; mount -t tmpfs -o size=768m tmpfs /dev/shm; mount -t tmpfs -o size=256m tmpfs /tmp
cd /opt/bennunet
echo "== guest: \$(uname -m), \$(nproc) cpus, \$(grep -m1 'CPU part' /proc/cpuinfo)"
cpu() { awk '{print \$14 + \$15}' /proc/\$NAVD/stat; }
# One replay, bounded: its report on stdout; if it fails or outlives 300 s, why (its
# stderr, and what navd is doing) instead of a guest that waits forever.
replay() {
    out=\$1; shift
    timeout 300 bin/bennunet replay "\$@" --models models --timeout-ms 60000 --out \$out 2>\$out.err > \$out.txt
    rc=\$?
    cat \$out.txt
    if [ \$rc -ne 0 ]; then {
        echo "   replay exit \$rc (143: timed out); its stderr:"; tail -5 \$out.err
        echo "   navd: \$(grep State /proc/\$NAVD/status 2>/dev/null || echo gone), wchan \$(cat /proc/\$NAVD/wchan 2>/dev/null)"
        for t in /proc/\$NAVD/task/*; do echo "   thread \$(cat \$t/comm 2>/dev/null): \$(grep State \$t/status 2>/dev/null) \$(cat \$t/wchan 2>/dev/null)"; done
    } >&2; fi
}
stages() { awk -F, 'NR > 1 && \$4 <= 1 { n++; for (k = 21; k <= 25; k++) s[k] += \$k; if (\$9 != 255) b++ } END { if (n) printf "   %.1f %.1f %.1f %.1f %.1f over %d frames, %d with two sectors\n", s[21]/n/1e3, s[22]/n/1e3, s[23]/n/1e3, s[24]/n/1e3, s[25]/n/1e3, n, b }' \$1; }
hz=100   # USER_HZ of the Debian arm64 kernel (busybox has no getconf)
# One configuration: navd with config \$2, lockstep over the sample, then ${RATE} frames/s
# over \$((60 * ${REPEAT})) frames, navd's CPU use and the mean per-stage latency.
variant() {
    tag=\$1; conf=\$2
    echo "==== \$3"
    bin/navd --config \$conf --telemetry /tmp/telemetry\$tag.bin --log-level warn &
    NAVD=\$!
    c0=\$(cpu); t0=\$(date +%s)
    echo "== lockstep, \$(grep -c ',test,' frames/labels.csv) frames"
    replay /tmp/lockstep\$tag --frames frames --navd-config \$conf | grep -v "^wrote"
    c1=\$(cpu); t1=\$(date +%s)
    echo "== ${RATE} frames/s, \$((60 * ${REPEAT})) frames"
    replay /tmp/rate\$tag --frames frames --rate ${RATE} --repeat ${REPEAT} --navd-config \$conf | grep -v "^wrote"
    c2=\$(cpu); t2=\$(date +%s)
    echo "== navd CPU: lockstep \$(( (c1 - c0) * 100 / hz / (t1 - t0 + 1) ))% of one core, at ${RATE}/s \$(( (c2 - c1) * 100 / hz / (t2 - t1 + 1) ))%"
    kill -TERM \$NAVD; wait \$NAVD
    bin/bennunet telemetry /tmp/telemetry\$tag.bin --csv /tmp/poses\$tag.csv > /dev/null
    echo "== mean per-stage latency of posed frames at ${RATE} frames/s and in lockstep, ms (preprocess, shift net, de-shift + sector net, regressors, pose; frames with two sectors' regressors):"
    stages /tmp/poses\$tag.csv
    echo "== the 3 slowest frames: sequence, stage ms as above, total ms (one stage or all of them slower?):"
    awk -F, 'NR > 1 && \$1 == "pose" { printf "%s %.1f %.1f %.1f %.1f %.1f %.1f\n", \$2, \$21/1e3, \$22/1e3, \$23/1e3, \$24/1e3, \$25/1e3, \$26/1e3 }' /tmp/poses\$tag.csv | sort -k7 -n -r | head -3 | sed 's/^/   /'
}
variant 0 config/navd.toml "config/navd.toml as committed (\$(grep -E '^(roll_source|lanes)' config/navd.toml | cut -d'#' -f1 | tr -s ' ' | tr '\\n' ' '))"
sed 's/^roll_source = .*/roll_source = "nets"/' config/navd.toml > /tmp/navd_nets.toml
variant 1 /tmp/navd_nets.toml "roll_source = nets (the roll nets on the helper thread beside the position nets)"
sed 's/^lanes = 2/lanes = 1/' config/navd.toml > /tmp/navd1.toml
grep -q '^lanes = 1' /tmp/navd1.toml || echo "   (config/navd.toml has no 'lanes = 2' line: this run is not one-lane)"
variant 2 /tmp/navd1.toml "lanes = 1 (every net on navd's loop thread: what the second core gains)"
echo "== one net alone (tract, one core), ms:"
for m in models/shift.int8.onnx models/sector.int8.onnx models/position_s00.int8.onnx models/roll_s00.int8.onnx bench/shift.float.onnx; do
    [ -f \$m ] && echo "   \$m \$(bin/bennunet nn-check \$m --shape 1,1,112,112 --runs 20 | grep -o '"latency_ms":[0-9.]*' | cut -d: -f2)"
done
echo "== done"
poweroff -f
INIT
chmod +x "$rd/init"
(cd "$rd" && find . | cpio -o -H newc --quiet | gzip -1) > "$work/initramfs.gz"
echo "qemu: $(qemu-system-aarch64 --version | head -1); kernel $(basename "$kernel")"
timeout 1500 qemu-system-aarch64 -M virt -cpu cortex-a72 -smp 2 -m 2048 -nographic -nic none -no-reboot \
    -kernel "$kernel" -initrd "$work/initramfs.gz" -append "console=ttyAMA0 rdinit=/init quiet loglevel=3" | tee "$work/bench.log"
