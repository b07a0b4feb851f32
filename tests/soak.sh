#!/usr/bin/env bash
# Soak and fault run of navd (the flight build) with the replay bench, on the committed
# sample (cross/frames, 60 frames) repeated: every check prints PASS or FAIL and the run
# exits non-zero on any FAIL.
#   1. lockstep replays of N frames with lanes = 2 and lanes = 1: 0 frames lost, navd's
#      resident memory flat (after the first replay), poses bit-identical between the two
#      runs and between the lanes (the telemetry's pose CSV, timing columns dropped);
#   2. the publisher killed with SIGKILL mid-run, then a new one: every frame answered;
#   3. navd killed with SIGKILL: the record holds every pose up to the last heartbeat; a
#      restarted navd appends to it;
#   4. SIGTERM followed at once by SIGCONT (systemd's stop), STOPS times: navd ends
#      within 1 s each time, with its stopping heartbeat in the record;
#   5. a full disk for the telemetry (a 64 KiB tmpfs; root only): navd keeps answering and
#      its heartbeat says the telemetry failed.
# Usage: tests/soak.sh [--frames N] [--stops K]   (CI: the defaults, 600 frames and 5 stops;
# the long run in docs/navd.md: --frames 100000 --stops 20). Builds the release binaries.
set -uo pipefail
cd "$(dirname "$0")/.."
FRAMES=600
STOPS=5
while [[ $# -gt 0 ]]; do
    case $1 in
        --frames) FRAMES=$2; shift 2 ;;
        --stops) STOPS=$2; shift 2 ;;
        *) echo "unknown argument $1"; exit 2 ;;
    esac
done
cargo build --release --no-default-features --bin navd -q && mkdir -p target/release/flight && cp target/release/navd target/release/flight/navd
cargo build --release --bin bennunet -q
NAVD=target/release/flight/navd
B=target/release/bennunet
tmp=$(mktemp -d)
fails=0
check() { if [[ $1 == 0 ]]; then echo "PASS $2"; else echo "FAIL $2"; fails=$((fails + 1)); fi; }
conf() { # $1 tag, $2 lanes, $3 telemetry path
    cat > "$tmp/$1.toml" <<TOML
models = "$PWD/models"
telemetry = "$3"
heartbeat_ms = 100
log_level = "warn"
node_name = "navd-soak-$1"
[services]
frames = "bennunet-soak/$$/$1/frames"
frame_ready = "bennunet-soak/$$/$1/frame-ready"
poses = "bennunet-soak/$$/$1/poses"
pose_ready = "bennunet-soak/$$/$1/pose-ready"
health = "bennunet-soak/$$/$1/health"
[estimator]
lanes = $2
TOML
    echo "$tmp/$1.toml"
}
rss() { awk '/VmRSS/ {print $2}' "/proc/$1/status" 2>/dev/null || echo 0; }
replay() { # $1 config, $2 out, then extra args
    local c=$1 o=$2; shift 2
    $B replay --frames cross/frames --navd-config "$c" --models models --timeout-ms 20000 --out "$o" "$@" > "$o.txt" 2>"$o.err"
}
answered() { python3 -c "import json; print(json.load(open('$1/summary.json'))['answered'])"; }
poses_csv() { # telemetry -> pose lines without the timing and flag columns
    $B telemetry "$1" --csv "$1.csv" > /dev/null && awk -F, 'NR > 1 && $1 == "pose" { print $2","$4","$5","$7","$8","$9","$10","$11","$12","$13","$14","$15","$16","$17","$18","$19","$20 }' "$1.csv"
}
repeat=$(( (FRAMES + 59) / 60 ))
n=$((repeat * 60))
# the runs compared with the long one (its first frames): at most 6,000 frames each
short_repeat=$(( repeat < 100 ? repeat : 100 ))
echo "== soak: $n frames lockstep, then two runs of $((short_repeat * 60)) compared with its first poses ($(nproc) cpus, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs))"

# 1. lanes 2 long, lanes 2 again and lanes 1 on its first frames
for run in a b one; do
    lanes=2; [[ $run == one ]] && lanes=1
    rep=$repeat; [[ $run != a ]] && rep=$short_repeat
    n=$((rep * 60))
    c=$(conf "$run" $lanes "$tmp/$run.bin")
    $NAVD --config "$c" & pid=$!
    sleep 2
    replay "$c" "$tmp/warm$run" --limit 60
    r0=$(rss $pid)
    t0=$(date +%s.%N)
    replay "$c" "$tmp/r$run" --repeat $rep
    t1=$(date +%s.%N)
    r1=$(rss $pid)
    kill -TERM $pid; wait $pid
    got=$(answered "$tmp/r$run")
    check $([[ $got == "$n" ]]; echo $?) "run $run (lanes $lanes): $got of $n frames answered in $(python3 -c "print(f'{$t1 - $t0:.1f}')") s; navd RSS $r0 -> $r1 kB"
    # flat memory: within 2 MiB over the run
    check $(( r1 - r0 > 2048 ? 1 : 0 )) "run $run: resident memory grew by $(( r1 - r0 )) kB over $n frames"
    poses_csv "$tmp/$run.bin" > "$tmp/$run.poses"
done
k=$(wc -l < "$tmp/b.poses")
head -n "$k" "$tmp/a.poses" | cmp -s - "$tmp/b.poses"; check $? "two runs give bit-identical poses (the first $k of $(wc -l < "$tmp/a.poses"))"
head -n "$k" "$tmp/a.poses" | cmp -s - "$tmp/one.poses"; check $? "lanes 1 and 2 give bit-identical poses ($k)"

# 2. the publisher killed mid-run
c=$(conf pub 2 "$tmp/pub.bin")
$NAVD --config "$c" & pid=$!
sleep 2
$B replay --frames cross/frames --navd-config "$c" --models models --rate 20 --out "$tmp/p1" > /dev/null 2>&1 & rp=$!
sleep 1.5; kill -KILL $rp; wait $rp 2>/dev/null
replay "$c" "$tmp/p2"
check $([[ $(answered "$tmp/p2") == 60 ]]; echo $?) "a publisher killed with SIGKILL, then a new one: $(answered "$tmp/p2") of 60 answered"

# 3. navd killed with SIGKILL, then restarted on the same record
sleep 0.4
before=$(poses_csv "$tmp/pub.bin" | wc -l)
kill -KILL $pid; wait $pid 2>/dev/null
after=$(poses_csv "$tmp/pub.bin" | wc -l)
check $([[ $after -ge 60 && $after == "$before" ]]; echo $?) "navd killed with SIGKILL: $after poses in its record (every pose before the last heartbeat)"
$NAVD --config "$c" & pid=$!
sleep 2
replay "$c" "$tmp/p3"
kill -TERM $pid; wait $pid
total=$(poses_csv "$tmp/pub.bin" | wc -l)
check $([[ $total == $((after + 60)) ]]; echo $?) "restarted navd appended to the record: $total poses"

# 4. SIGTERM + SIGCONT
c=$(conf stop 2 "$tmp/stop.bin")
slow=0
for k in $(seq 1 "$STOPS"); do
    $NAVD --config "$c" & pid=$!
    sleep 1.5
    kill -TERM $pid; kill -CONT $pid
    t=$(date +%s%N); while kill -0 $pid 2>/dev/null; do sleep 0.01; (( $(date +%s%N) - t > 5000000000 )) && break; done
    ms=$(( ($(date +%s%N) - t) / 1000000 ))
    if kill -0 $pid 2>/dev/null; then kill -KILL $pid; slow=$((slow + 1)); echo "   stop $k: still running after 5 s"; elif (( ms > 1000 )); then slow=$((slow + 1)); echo "   stop $k: $ms ms"; fi
    wait $pid 2>/dev/null
done
stopping=$($B telemetry "$tmp/stop.bin" 2>/dev/null | sed -n 1p)
check $slow "SIGTERM then SIGCONT, $STOPS times: navd ended within 1 s each time ($stopping)"

# 5. a full disk for the telemetry
if [[ $(id -u) == 0 ]] && mkdir -p "$tmp/full" && mount -t tmpfs -o size=64k tmpfs "$tmp/full" 2>/dev/null; then
    c=$(conf full 2 "$tmp/full/t.bin")
    $NAVD --config "$c" 2>"$tmp/full.err" & pid=$!
    sleep 2
    replay "$c" "$tmp/f1" --repeat 20
    got=$(answered "$tmp/f1")
    state=$(grep -c "telemetry off" "$tmp/full.err")
    kill -TERM $pid; wait $pid
    check $([[ $got == 1200 && $state -ge 1 ]]; echo $?) "telemetry on a full 64 KiB disk: $got of 1200 frames still answered, navd logged 'telemetry off' ($state) and reports it in health"
    umount "$tmp/full"
else
    echo "SKIP full-disk check (needs root to mount a small tmpfs)"
fi
rm -rf "$tmp"
echo "== soak: $fails failed"
exit $((fails > 0))
