#!/usr/bin/env bash
# The acceptance benchmark on an emulated dual-core ARM64 machine: boots
# qemu-system-aarch64 -M virt -cpu cortex-a72 -smp 2 (Debian's arm64 kernel, a busybox
# initramfs holding the flight image, tmpfs on /dev/shm and /tmp, no network) and runs
# navd and the replay bench inside the guest on the committed sample (cross/frames), for
# one or more variants (a bundle and a navd config each), side by side in the same boot:
#   0. warm-up: each variant's navd and one lockstep pass, not counted (the emulator's
#      first translation of every code path);
#   then ROUNDS rounds, interleaved (A B, then B A, ...), each variant in each round:
#   1. lockstep (each frame waits for its pose): the loop's full speed;
#   2. 1,020 frames at 12 frames/s (the sample 17 times over): deadline misses, drops.
# A calibration workload (the image's shift net alone, `nn-check --runs 20`) runs at the
# start and at the end of the boot; the host's CPU model and load average are logged
# before and after. The guest prints one `BENCH {json}` line per variant per round;
# cross/bench_report.py turns the log into target/qemu-system/bench.json and the report
# (each variant's figures and their ratios to the first variant).
#
# Usage: cross/qemu-system-bench.sh [VARIANT...] [--rounds N] [--rate HZ] [--repeat N]
#                                   [--lockstep-repeat N] [--icount [--icount-shift N]] [--extras]
#                                   [--frames DIR]
#   VARIANT: --bundle DIR | --bundle ref:REV   [--navd-config FILE] [--name NAME] [--files "F..."]
#     --bundle DIR      a models directory (manifest.toml and *.onnx), e.g. models
#     --bundle ref:REV  the models/ folder of git revision REV (git archive, into
#                       target/qemu-system/refs/REV), e.g. ref:c290fa7 (bundle 7)
#     --navd-config F   the navd config of the preceding --bundle (default config/navd.toml;
#                       its `models` key is overridden with the variant's bundle)
#     --name NAME       the preceding variant's name (default: from bundle and config)
#     --files "F..."    files copied beside the preceding variant's navd.toml (its paths
#                       are relative to it): e.g. the refinement lane's shape model and
#                       albedo map
#   --frames DIR      the sample: a labelled set (labels.csv, images/) instead of
#                     cross/frames, e.g. consecutive frames of a trajectory set (the
#                     filter and the refinement lane need a trajectory)
#   No --bundle: one variant, the working tree's models/trunk (what config/navd.toml flies) with it.
#   --extras          adds bundle 7 (models/) with roll_source = "nets" and with
#                     lanes = 1 (the configurations of the runs before issue 19)
#   --rounds N        rounds (default 2); --repeat N: the 60-frame sample N times at the
#                     rate (default 17: 1,020 frames); --rate HZ (default 12)
#   --lockstep-repeat N  the sample N times in each lockstep pass (default 5: 300 frames,
#                     long enough that host drift averages out in wall-clock mode, and
#                     that with --icount the two or three of navd's heartbeats a 60-frame
#                     pass holds no longer move its mean by 1.2 %)
#   --icount          deterministic mode: -icount shift=N,align=off,sleep=off (default
#                     N = 0: the guest's two cores together execute 10^9 instructions per
#                     second of guest time); single-threaded TCG (the vCPUs round-robin),
#                     so it measures relative cost, not the real-time 12 frames/s figure
# Output in target/qemu-system/: bench.log (the console), bench.json, report.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
RATE=12; REPEAT=17; ROUNDS=2; ICOUNT=0; SHIFT=0; EXTRAS=0; LREPEAT=
bundles=(); configs=(); names=(); files=(); FRAMES=
while [[ $# -gt 0 ]]; do
    case $1 in
        --bundle) bundles+=("${2:?--bundle needs DIR or ref:REV}"); configs+=(config/navd.toml); names+=(""); files+=(""); shift 2 ;;
        --files)
            [[ ${#bundles[@]} -gt 0 ]] || { echo "--files applies to the preceding --bundle: give a --bundle first"; exit 2; }
            files[-1]=${2:?--files needs a list of files}; shift 2 ;;
        --frames) FRAMES=${2:?--frames needs a directory}; [[ -f $FRAMES/labels.csv ]] || { echo "--frames $FRAMES: no labels.csv there"; exit 2; }; shift 2 ;;
        --navd-config)
            [[ ${#bundles[@]} -gt 0 ]] || { echo "--navd-config applies to the preceding --bundle: give a --bundle first"; exit 2; }
            configs[-1]=${2:?--navd-config needs a file}; shift 2 ;;
        --name)
            [[ ${#bundles[@]} -gt 0 ]] || { echo "--name applies to the preceding --bundle: give a --bundle first"; exit 2; }
            names[-1]=${2:?--name needs a name}; shift 2 ;;
        --rate) RATE=$2; shift 2 ;;
        --repeat) REPEAT=$2; shift 2 ;;
        --lockstep-repeat) LREPEAT=$2; shift 2 ;;
        --rounds) ROUNDS=$2; shift 2 ;;
        --icount) ICOUNT=1; shift ;;
        --icount-shift) ICOUNT=1; SHIFT=$2; shift 2 ;;
        --extras) EXTRAS=1; shift ;;
        -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d' | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "unknown argument $1 (see --help)"; exit 2 ;;
    esac
done
[[ -n $LREPEAT ]] || LREPEAT=5
[[ $ROUNDS =~ ^[1-9][0-9]*$ && $REPEAT =~ ^[1-9][0-9]*$ && $LREPEAT =~ ^[1-9][0-9]*$ && $SHIFT =~ ^[0-9]+$ ]] || { echo "--rounds, --repeat, --lockstep-repeat and --icount-shift take whole numbers"; exit 2; }
if [[ ${#bundles[@]} -eq 0 ]]; then bundles=(models/trunk); configs=(config/navd.toml); names=(""); files=(""); fi
work=target/qemu-system
mkdir -p "$work/debs" "$work/refs" "$work/configs"
if ((EXTRAS)); then
    sed 's/^roll_source = .*/roll_source = "nets"/' config/navd.toml > "$work/configs/navd_nets.toml"
    sed 's/^lanes = 2/lanes = 1/' config/navd.toml > "$work/configs/navd_lanes1.toml"
    grep -q '^lanes = 1' "$work/configs/navd_lanes1.toml" || echo "   (config/navd.toml has no 'lanes = 2' line: the lanes1 variant is not one-lane)"
    bundles+=(models models); configs+=("$work/configs/navd_nets.toml" "$work/configs/navd_lanes1.toml"); names+=(roll-nets lanes1); files+=("" "")
fi
# Each variant's bundle directory on this machine (ref:REV extracted) and its name.
dirs=()
for i in "${!bundles[@]}"; do
    b=${bundles[$i]}; c=${configs[$i]}
    [[ -f $c ]] || { echo "navd config $c (variant $((i + 1))) does not exist"; exit 2; }
    if [[ $b == ref:* ]]; then
        rev=${b#ref:}
        sha=$(git rev-parse --verify --quiet "$rev^{commit}") || { echo "--bundle $b: no git revision $rev"; exit 2; }
        d=$work/refs/${sha:0:12}
        if [[ ! -f $d/models/manifest.toml ]]; then
            rm -rf "$d" && mkdir -p "$d"
            git archive --format=tar "$sha" models | tar -x -C "$d" || { echo "--bundle $b: revision $rev has no models/"; exit 2; }
        fi
        d=$d/models
        auto=ref-${rev//[^A-Za-z0-9._-]/_}
    else
        d=$b
        auto=$(basename "$b")
    fi
    [[ -f $d/manifest.toml ]] || { echo "--bundle $b: no manifest.toml in $d"; exit 2; }
    for f in ${files[$i]}; do [[ -f $f ]] || { echo "--files: $f (variant $((i + 1))) does not exist"; exit 2; }; done
    [[ $c == config/navd.toml ]] || auto="$auto+$(basename "$c" .toml)"
    n=${names[$i]:-$auto}
    [[ $n =~ ^[A-Za-z0-9._+-]+$ ]] || { echo "variant name '$n': letters, digits and . _ + - only"; exit 2; }
    # the same bundle twice (an A/A run) gets distinct names: models, models#2
    k=1; m=$n
    for p in "${names[@]:0:$i}"; do [[ $p == "$m" || $p == "$m#"* ]] && k=$((k + 1)); done
    ((k > 1)) && n="$n#$k"
    names[$i]=$n; dirs+=("$d")
done
cross/setup.sh --system
# Debian's arm64 kernel and a static busybox (downloaded once, kept in target/).
if ! dpkg --print-foreign-architectures | grep -q arm64; then dpkg --add-architecture arm64 && apt-get update -qq; fi
(cd "$work/debs" && { ls busybox-static_*arm64.deb >/dev/null 2>&1 || apt-get download -qq busybox-static:arm64; } \
    && { ls linux-image-*arm64*.deb >/dev/null 2>&1 || apt-get download -qq "$(apt-cache depends linux-image-arm64:arm64 | awk '/Depends: linux-image-[0-9]/{print $2}')"; }) 2>&1 | grep -v "unsandboxed" || true
rm -rf "$work/x" && mkdir -p "$work/x"
for d in "$work"/debs/*.deb; do dpkg-deb -x "$d" "$work/x"; done
kernel=$(ls "$work"/x/boot/vmlinuz-* | head -1)
# Always rebuilt (incremental): a stale image would time an old bundle or binary.
cross/build-steps.sh target/bennunet-image flight
# initramfs: busybox, the aarch64 glibc, the image, and each variant's bundle and config
# under /opt/bennunet/variants/NAME/{models,navd.toml} (the image's own models/ stays
# for the calibration workload).
rd=$work/initramfs
rm -rf "$rd" && mkdir -p "$rd"/{bin,lib,proc,sys,dev,tmp,opt}
cp "$work/x/bin/busybox" "$rd/bin/"
for l in ld-linux-aarch64.so.1 libc.so.6 libm.so.6 libgcc_s.so.1; do cp -L /usr/aarch64-linux-gnu/lib/$l "$rd/lib/"; done
cp -r target/bennunet-image/opt/bennunet "$rd/opt/"
list=""
for i in "${!names[@]}"; do
    v=$rd/opt/bennunet/variants/${names[$i]}
    mkdir -p "$v/models"
    cp "${dirs[$i]}"/manifest.toml "${dirs[$i]}"/*.onnx "$v/models/"
    cp "${configs[$i]}" "$v/navd.toml"
    for f in ${files[$i]}; do cp "$f" "$v/"; done
    list="$list ${names[$i]}"
done
if [[ -n $FRAMES ]]; then
    rm -rf "$rd/opt/bennunet/frames" && mkdir -p "$rd/opt/bennunet/frames/images"
    cp "$FRAMES/labels.csv" "$rd/opt/bennunet/frames/"
    awk -F, 'NR > 1 && $2 == "test" { print $1 }' "$FRAMES/labels.csv" | while read -r f; do cp "$FRAMES/$f" "$rd/opt/bennunet/frames/images/"; done
fi
# The same names reversed (the even rounds' order).
rlist=""
for n in $list; do rlist=" $n$rlist"; done
mode=wallclock; ((ICOUNT)) && mode="icount shift=$SHIFT"
cat > "$rd/init" <<INIT
#!/bin/busybox sh
/bin/busybox --install -s /bin
mount -t proc proc /proc; mount -t sysfs sys /sys; mount -t devtmpfs dev /dev
mkdir -p /dev/shm; mount -t tmpfs -o size=768m tmpfs /dev/shm; mount -t tmpfs -o size=256m tmpfs /tmp
cd /opt/bennunet
echo "== guest: \$(uname -m), \$(nproc) cpus, \$(grep -m1 'CPU part' /proc/cpuinfo)"
if [ $ICOUNT = 1 ]; then echo 0 > /proc/sys/kernel/randomize_va_space; fi
cpu() { awk '{print \$14 + \$15}' /proc/\$NAVD/stat; }
up() { cut -d' ' -f1 /proc/uptime; }
hz=100   # USER_HZ of the Debian arm64 kernel (busybox has no getconf)
# One replay, bounded: its report on stdout; if it fails or outlives 600 s, why (its
# stderr, and what navd is doing) instead of a guest that waits forever.
replay() {
    out=\$1; shift
    rm -rf \$out
    timeout 600 bin/bennunet replay "\$@" --timeout-ms 60000 --out \$out 2>\$out.err > \$out.txt
    rc=\$?
    grep -v "^wrote" \$out.txt
    if [ \$rc -ne 0 ]; then {
        echo "   replay exit \$rc (143: timed out); its stderr:"; tail -5 \$out.err
        echo "   navd: \$(grep State /proc/\$NAVD/status 2>/dev/null || echo gone), wchan \$(cat /proc/\$NAVD/wchan 2>/dev/null)"
        for t in /proc/\$NAVD/task/*; do echo "   thread \$(cat \$t/comm 2>/dev/null): \$(grep State \$t/status 2>/dev/null) \$(cat \$t/wchan 2>/dev/null)"; done
    } >&2; fi
}
# The poses a replay got back (its poses.bin, telemetry framing) as JSON: the mean frame
# time (capture to pose) over all answered frames, and each stage's mean over the posed
# frames (status ok or low_confidence), by column name (every *_us column but total_us).
stages() {
    bin/bennunet telemetry \$1/poses.bin --csv \$1/poses.csv > /dev/null 2>&1 || { echo '{}'; return; }
    awk -F, 'NR == 1 { for (k = 1; k <= NF; k++) { c[\$k] = k; if (\$k ~ /_us\$/ && \$k != "total_us") { s[++m] = k; name[m] = substr(\$k, 1, length(\$k) - 3) } } next }
        { a++; tot += \$c["total_us"] }
        \$c["status"] <= 1 { n++; for (j = 1; j <= m; j++) sum[j] += \$s[j]; if (\$c["second_sector"] != 255) b++ }
        END { printf "{\"answered\":%d,\"mean_ms\":%.3f,\"posed\":%d,\"two_sectors\":%d", a, a ? tot / a / 1e3 : 0, n, b
              for (j = 1; j <= m; j++) printf ",\"%s_ms\":%.3f", name[j], n ? sum[j] / n / 1e3 : 0
              print "}" }' \$1/poses.csv
}
js() { if [ -f \$1/summary.json ]; then tr -d ' \n' < \$1/summary.json; else echo null; fi; }
# One variant in one round: navd with the variant's bundle and config, lockstep over the
# sample, then ${RATE} frames/s over \$((60 * ${REPEAT})) frames; its BENCH line.
# Round 0 is the warm-up: lockstep only, no BENCH line.
variant() {
    name=\$1; rn=\$2; v=variants/\$1
    # the warm-up's lockstep pass only translates the code: the sample once
    lrep=${LREPEAT}; [ \$rn = 0 ] && lrep=1
    echo "==== \$name, round \$rn\$([ \$rn = 0 ] && echo ' (warm-up, not counted)')"
    bin/navd --config \$v/navd.toml --models \$v/models --telemetry /tmp/telemetry.bin --log-level warn &
    NAVD=\$!
    c0=\$(cpu); u0=\$(up)
    echo "== lockstep, \$(grep -c ',test,' frames/labels.csv) frames x \$lrep"
    replay /tmp/lockstep --frames frames --repeat \$lrep --navd-config \$v/navd.toml --models \$v/models
    c1=\$(cpu); u1=\$(up)
    if [ \$rn != 0 ]; then
        echo "== ${RATE} frames/s, \$(grep -c ',test,' frames/labels.csv) frames x ${REPEAT}"
        replay /tmp/rate --frames frames --rate ${RATE} --repeat ${REPEAT} --navd-config \$v/navd.toml --models \$v/models
    fi
    c2=\$(cpu); u2=\$(up)
    kill -TERM \$NAVD; wait \$NAVD
    rm -f /tmp/telemetry.bin
    [ \$rn = 0 ] && return
    pl=\$(awk -v c=\$((c1 - c0)) -v a=\$u0 -v b=\$u1 -v h=\$hz 'BEGIN { printf "%.1f", c * 100 / h / (b - a) }')
    pr=\$(awk -v c=\$((c2 - c1)) -v a=\$u1 -v b=\$u2 -v h=\$hz 'BEGIN { printf "%.1f", c * 100 / h / (b - a) }')
    echo "== navd CPU: lockstep \$pl% of one core, at ${RATE}/s \$pr%"
    sl=\$(stages /tmp/lockstep); sr=\$(stages /tmp/rate)
    echo "== per-stage means, ms (posed frames), lockstep: \$sl"
    echo "==                                       ${RATE}/s: \$sr"
    echo "== the 3 slowest frames at ${RATE}/s: sequence, stage ms (preprocess shift sector regress pose), total ms:"
    awk -F, 'NR == 1 { for (k = 1; k <= NF; k++) c[\$k] = k; next } { printf "%s %.1f %.1f %.1f %.1f %.1f %.1f\n", \$c["frame_sequence"], \$c["preprocess_us"]/1e3, \$c["shift_us"]/1e3, \$c["sector_us"]/1e3, \$c["regress_us"]/1e3, \$c["pose_us"]/1e3, \$c["total_us"]/1e3 }' /tmp/rate/poses.csv 2>/dev/null | sort -k7 -n -r | head -3 | sed 's/^/   /'
    echo "BENCH {\"variant\":\"\$name\",\"round\":\$rn,\"uptime_s\":[\$u0,\$u2],\"navd_cpu_pct\":{\"lockstep\":\$pl,\"rate\":\$pr},\"lockstep\":\$(js /tmp/lockstep),\"rate\":\$(js /tmp/rate),\"lockstep_stages\":\$sl,\"rate_stages\":\$sr}"
}
# The calibration workload: the image's shift net alone, 20 runs (tract, one core).
calib() {
    ms=\$(bin/bennunet nn-check models/shift.int8.onnx --shape 1,1,112,112 --runs 20 | grep -o '"latency_ms":[0-9.]*' | cut -d: -f2)
    echo "CALIB {\"at\":\"\$1\",\"workload\":\"nn-check models/shift.int8.onnx --shape 1,1,112,112 --runs 20\",\"ms\":\${ms:-null},\"uptime_s\":\$(up)}"
}
calib start
for n in$list; do variant \$n 0; done
r=1
while [ \$r -le $ROUNDS ]; do
    # Odd rounds in the given order, even rounds reversed (A B, B A, ...): a host that
    # drifts steadily during the boot then weighs on every variant alike.
    if [ \$((r % 2)) -eq 1 ]; then order="$list"; else order="$rlist"; fi
    for n in \$order; do variant \$n \$r; done
    r=\$((r + 1))
done
echo "== one net alone (tract, one core), ms, per variant's bundle:"
for n in$list; do
    for m in shift.int8.onnx sector.int8.onnx position_s00.int8.onnx roll_s00.int8.onnx; do
        [ -f variants/\$n/models/\$m ] && echo "   \$n/\$m \$(bin/bennunet nn-check variants/\$n/models/\$m --shape 1,1,112,112 --runs 20 | grep -o '"latency_ms":[0-9.]*' | cut -d: -f2)"
    done
done
[ -f bench/shift.float.onnx ] && echo "   bench/shift.float.onnx \$(bin/bennunet nn-check bench/shift.float.onnx --shape 1,1,112,112 --runs 20 | grep -o '"latency_ms":[0-9.]*' | cut -d: -f2)"
calib end
echo "== done"
poweroff -f
INIT
chmod +x "$rd/init"
(cd "$rd" && find . | cpio -o -H newc --quiet | gzip -1) > "$work/initramfs.gz"
qemu_version=$(qemu-system-aarch64 --version | head -1)
# -icount: instruction counting drives the guest clock (2^SHIFT ns per instruction, both
# vCPUs together), align=off (no pacing to the host clock), sleep=off (an idle guest's
# clock jumps to the next timer); it rules out multi-threaded TCG. dtb-randomness=off
# and no address-space randomisation in the guest keep two boots alike.
if ((ICOUNT)); then
    machine=virt,dtb-randomness=off; accel=(-accel tcg,thread=single -icount "shift=$SHIFT,align=off,sleep=off"); append=" nokaslr"
else
    machine=virt; accel=(); append=""
fi
host_line() {
    python3 - "$@" <<'PY'
import json, sys, os, platform, subprocess, datetime
tag, mode, qemu, kernel, rounds, rate, repeat, lrepeat, *variants = sys.argv[1:]
model = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), platform.processor())
rev = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True).stdout.strip()
dirty = subprocess.run(["git", "--no-optional-locks", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True).stdout.strip() != ""
line = {"at": tag, "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "cpu_model": model, "host_cpus": os.cpu_count(), "loadavg": open("/proc/loadavg").read().split()[:3],
        "mode": mode, "qemu": qemu, "kernel": kernel, "git": rev + ("+dirty" if dirty else ""),
        "rounds": int(rounds), "rate_hz": float(rate), "repeat": int(repeat), "lockstep_repeat": int(lrepeat),
        "variants": [dict(zip(("name", "bundle", "config"), v.split("|"))) for v in variants]}
print(("HOST " if tag == "start" else "HOSTEND ") + json.dumps(line))
PY
}
vspec=(); for i in "${!names[@]}"; do vspec+=("${names[$i]}|${bundles[$i]}|${configs[$i]}"); done
hargs=("$mode" "$qemu_version" "$(basename "$kernel")" "$ROUNDS" "$RATE" "$REPEAT" "$LREPEAT" "${vspec[@]}")
# a bound on the boot: ~4 min of start-up, calibration and warm-up, ~3 min per variant and
# round, and 20 s more per repeat of the lockstep sample
limit=$((240 + (160 + 20 * LREPEAT) * ${#names[@]} * (ROUNDS + 1)))
{
    host_line start "${hargs[@]}"
    echo "qemu: $qemu_version; kernel $(basename "$kernel"); mode $mode; variants:$list; rounds $ROUNDS"
    t0=$(date +%s)
    timeout $limit qemu-system-aarch64 -M $machine -cpu cortex-a72 -smp 2 -m 2048 "${accel[@]}" -nographic -nic none -no-reboot \
        -kernel "$kernel" -initrd "$work/initramfs.gz" -append "console=ttyAMA0 rdinit=/init quiet loglevel=3$append" || echo "qemu exit $? (124: past the ${limit} s bound)"
    echo "host wall time of the boot: $(( $(date +%s) - t0 )) s"
    host_line end "${hargs[@]}"
} | sed -u 's/\r//g' | tee "$work/bench.log"
python3 cross/bench_report.py "$work/bench.log" --json "$work/bench.json" | tee "$work/report.txt"
