#!/usr/bin/env python3
"""The report of cross/qemu-system-bench.sh (python3 standard library only).

    cross/bench_report.py LOG|bench.json [--json OUT] [--compare OTHER] [--docs FILE --label LABEL]

LOG is the bench's console log (target/qemu-system/bench.log or a committed
docs/arm64_bench_*.log): its HOST / CALIB / BENCH / HOSTEND lines (one JSON object each)
are the data. --json writes them, with each variant's figures over its rounds and their
ratios to the first variant, as bench.json. The report goes to stdout. --compare OTHER
(another log or bench.json of the same variants) prints how far this run's absolute
figures are from OTHER's (the run-to-run check of --icount). --docs FILE --label LABEL
replaces what lies between the markers `<!-- bench:LABEL -->` and `<!-- /bench:LABEL -->`
in FILE with this run's markdown table (calibration line, host, mode and date kept).
"""

import argparse
import json
import math
import re
import sys
from pathlib import Path

LINE = re.compile(r"^(HOST|HOSTEND|CALIB|BENCH) (\{.*\})\s*$")
NET_ALONE = re.compile(r"^   (\S+\.onnx) ([0-9.]+)\s*$")
BOOT_WALL = re.compile(r"^host wall time of the boot: (\d+) s")
FAILED = re.compile(r"^(qemu exit .*|   replay exit .*)$")


def parse_log(text):
    """The log's records: host lines, calibrations, one BENCH record per variant per round."""
    run = {"host": None, "host_end": None, "calibration": {}, "records": [], "net_alone_ms": {}, "boot_wall_s": None, "failures": []}
    for raw in text.splitlines():
        line = raw.replace("\r", "")
        m = LINE.match(line)
        if m:
            kind, body = m.groups()
            try:
                obj = json.loads(body)
            except json.JSONDecodeError as e:
                run["failures"].append(f"unreadable {kind} line ({e}): {body[:120]}")
                continue
            if kind == "HOST":
                run["host"] = obj
            elif kind == "HOSTEND":
                run["host_end"] = obj
            elif kind == "CALIB":
                run["calibration"][obj.get("at", "?")] = obj
            else:
                run["records"].append(obj)
            continue
        m = NET_ALONE.match(line)
        if m:
            run["net_alone_ms"][m.group(1)] = float(m.group(2))
            continue
        m = BOOT_WALL.match(line)
        if m:
            run["boot_wall_s"] = int(m.group(1))
            continue
        m = FAILED.match(line)
        if m:
            run["failures"].append(m.group(1).strip())
    if run["host"] is None:
        raise SystemExit("no HOST line: not a log of cross/qemu-system-bench.sh (issue 19 or later)")
    return run


def mean(xs):
    xs = [x for x in xs if x is not None]
    return sum(xs) / len(xs) if xs else None


def wmean(pairs):
    """Mean of values weighted by counts: [(value, count)]."""
    pairs = [(v, n) for v, n in pairs if v is not None and n]
    n = sum(n for _, n in pairs)
    return sum(v * k for v, k in pairs) / n if n else None


def ms(us):
    return None if us is None else us / 1e3


def stage_names(records):
    names = []
    for r in records:
        for key in (r.get("rate_stages") or {}):
            if key.endswith("_ms") and key != "mean_ms" and key[:-3] not in names:
                names.append(key[:-3])
    return names


def phase(rs, key, stages_key, names):
    """One phase (lockstep or rate) of a variant over its rounds."""
    ss = [r.get(key) or {} for r in rs]
    st = [r.get(stages_key) or {} for r in rs]
    out = {
        "rounds": len(rs),
        "frames": sum(s.get("frames", 0) for s in ss),
        "answered": sum(s.get("answered", 0) for s in ss),
        "unanswered": sum(s.get("unanswered", 0) for s in ss),
        "frames_per_s": mean([s.get("frames_per_s") for s in ss]),
        "frames_per_s_rounds": [s.get("frames_per_s") for s in ss],
        "mean_ms": wmean([(t.get("mean_ms"), t.get("answered")) for t in st]),
        "p50_ms": mean([ms(s.get("latency_us_p50")) for s in ss]),
        "p99_ms": mean([ms(s.get("latency_us_p99")) for s in ss]),
        "max_ms": max([ms(s.get("latency_us_max")) or 0.0 for s in ss], default=None),
        "deadline_misses": sum(s.get("deadline_misses", 0) for s in ss),
        "deadline_misses_rounds": [s.get("deadline_misses") for s in ss],
        "dropped": sum(s.get("dropped", 0) for s in ss),
        "missed": sum(s.get("missed", 0) or 0 for s in ss),
        "posed": sum(t.get("posed", 0) for t in st),
        "two_sectors": sum(t.get("two_sectors", 0) for t in st),
        "stages_ms": {n: wmean([(t.get(n + "_ms"), t.get("posed")) for t in st]) for n in names},
    }
    return out


RATIO_KEYS = [("lockstep", "frames_per_s"), ("lockstep", "mean_ms"), ("rate", "mean_ms"), ("rate", "p99_ms")]


def ratio(a, b):
    return None if a is None or b in (None, 0) else a / b


def paired_ratios(records, name, first, snames):
    """Each figure's ratio to the first variant's, taken within each round (the two ran
    minutes apart in the same boot) and combined over the rounds as a geometric mean: a
    host that drifts during the boot moves both figures of a round alike, and with the
    rounds' order alternating (A B, B A) a steady drift cancels; a ratio of means over
    the whole boot would keep it."""
    by_round = {}
    for r in records:
        by_round.setdefault(r.get("round", 0), {})[r.get("variant")] = r
    def figures(r):
        ph = {p: phase([r], p, p + "_stages", snames) for p in ("lockstep", "rate")}
        out = {f"{p}.{k}": ph[p][k] for p, k in RATIO_KEYS}
        out.update({f"rate.stages.{n}": ph["rate"]["stages_ms"].get(n) for n in snames})
        return out

    logs = {}
    for rd in sorted(by_round):
        a, b = by_round[rd].get(name), by_round[rd].get(first)
        if a is None or b is None:
            continue
        fa, fb = figures(a), figures(b)
        for k in fa:
            x = ratio(fa[k], fb[k])
            logs.setdefault(k, [])
            if x is not None and x > 0:
                logs[k].append(math.log(x))
    return {k: (math.exp(sum(v) / len(v)) if v else None) for k, v in logs.items()}


def summarise(run):
    host = run["host"]
    names = [v["name"] for v in host["variants"]]
    snames = stage_names(run["records"])
    variants = []
    for v in host["variants"]:
        rs = sorted((r for r in run["records"] if r.get("variant") == v["name"]), key=lambda r: r.get("round", 0))
        variants.append(
            dict(
                v,
                rounds=[r.get("round") for r in rs],
                lockstep=phase(rs, "lockstep", "lockstep_stages", snames),
                rate=phase(rs, "rate", "rate_stages", snames),
                navd_cpu_pct={k: mean([(r.get("navd_cpu_pct") or {}).get(k) for r in rs]) for k in ("lockstep", "rate")},
                net_alone_ms={k.split("/", 1)[1]: x for k, x in run["net_alone_ms"].items() if k.split("/", 1)[0] == v["name"]},
            )
        )
    first = variants[0] if variants else None
    for v in variants:
        v["ratio_of_means"] = {f"{p}.{k}": ratio(v[p][k], first[p][k]) for p, k in RATIO_KEYS}
        v["ratio_of_means"].update({f"rate.stages.{n}": ratio(v["rate"]["stages_ms"].get(n), first["rate"]["stages_ms"].get(n)) for n in snames})
        v["ratio_to_first"] = paired_ratios(run["records"], v["name"], first["name"], snames)
    cal = {k: c.get("ms") for k, c in run["calibration"].items()}
    return {
        "host": host,
        "host_end": run["host_end"],
        "calibration": {"workload": next((c.get("workload") for c in run["calibration"].values()), None), **{f"{k}_ms": x for k, x in cal.items()}},
        "boot_wall_s": run["boot_wall_s"],
        "failures": run["failures"],
        "stage_names": snames,
        "variants": variants,
        "records": run["records"],
        "complete": all(len(v["rounds"]) == host["rounds"] for v in variants) and not run["failures"],
        "variant_names": names,
    }


def load(path):
    text = Path(path).read_text()
    if text.lstrip().startswith("{"):
        return json.loads(text)
    return summarise(parse_log(text))


def f(x, d=1, dash="-"):
    return dash if x is None else f"{x:.{d}f}"


def r3(x):
    return "-" if x is None else f"{x:.3f}"


def sent_per_round(s, phase, default):
    """Frames one variant's round sent in `phase` ("lockstep" or "rate"), from its BENCH
    record (the sample may be a --frames set, not the 60 frames of cross/frames)."""
    for r in s.get("records", []):
        n = (r.get(phase) or {}).get("frames")
        if n:
            return n
    return default


def header_lines(s):
    h, e, c = s["host"], s["host_end"] or {}, s["calibration"]
    frames = sent_per_round(s, "rate", 60 * h["repeat"])
    lock = sent_per_round(s, "lockstep", 60 * h.get("lockstep_repeat", 1))
    lines = [
        f"mode: {h['mode']}; {h['date']}; git {h['git']}; {h['qemu']}; guest kernel {h['kernel']}",
        f"host: {h['cpu_model']}, {h['host_cpus']} CPUs; load average before {' '.join(h['loadavg'])}, after {' '.join(e.get('loadavg', ['?']))}"
        + (f"; boot {s['boot_wall_s']} s wall" if s.get("boot_wall_s") is not None else ""),
        f"calibration ({c.get('workload')}): {f(c.get('start_ms'), 2)} ms at the start, {f(c.get('end_ms'), 2)} ms at the end of the boot",
        f"{h['rounds']} rounds interleaved, each: lockstep over {lock:,} frames (the sample"
        + (f" x {h['lockstep_repeat']}" if h.get("lockstep_repeat", 1) > 1 else "")
        + f"), then {frames:,} frames at {h['rate_hz']:g} frames/s; ratios to the first variant paired by round (geometric mean over the rounds)",
    ]
    return lines


def text_report(s):
    out = header_lines(s)
    names = s["stage_names"]
    for v in s["variants"]:
        lk, rt, rr = v["lockstep"], v["rate"], v["ratio_to_first"]
        out.append(f"\n{v['name']}: bundle {v['bundle']}, config {v['config']}, rounds {v['rounds']}")
        out.append(
            f"  lockstep: {f(lk['frames_per_s'], 2)} frames/s (rounds {', '.join(f(x, 2) for x in lk['frames_per_s_rounds'])}), "
            f"mean / p99 / max {f(lk['mean_ms'])} / {f(lk['p99_ms'])} / {f(lk['max_ms'])} ms, misses {lk['deadline_misses']}"
        )
        out.append(
            f"  {s['host']['rate_hz']:g} frames/s: {rt['answered']} of {rt['frames']} answered, mean / p99 / max {f(rt['mean_ms'])} / {f(rt['p99_ms'])} / {f(rt['max_ms'])} ms, "
            f"deadline misses {rt['deadline_misses']} (per round {', '.join(str(x) for x in rt['deadline_misses_rounds'])}), drops {rt['dropped']}, never received {rt['missed']}"
        )
        out.append(
            "  stage means ms at the rate (posed frames): "
            + ", ".join(f"{n} {f(rt['stages_ms'].get(n), 2)}" for n in names)
            + f"; {rt['two_sectors']} of {rt['posed']} with two sectors; navd CPU {f(v['navd_cpu_pct']['rate'], 0)} % of one core"
        )
        if v["net_alone_ms"]:
            out.append("  one net alone ms: " + ", ".join(f"{k.split('.')[0]} {x:.1f}" for k, x in v["net_alone_ms"].items()))
        out.append(
            "  ratio to the first variant: "
            + ", ".join(f"{k} {r3(x)}" for k, x in rr.items() if not k.startswith("rate.stages."))
            + "; stages "
            + ", ".join(f"{k.rsplit('.', 1)[1]} {r3(x)}" for k, x in rr.items() if k.startswith("rate.stages."))
        )
    if s["failures"]:
        out.append("\nFAILURES: " + "; ".join(s["failures"]))
    if not s["complete"]:
        out.append("\nINCOMPLETE: not every variant has every round")
    return "\n".join(out)


def compare(s, o):
    """This run's absolute figures against another run's (same variant names)."""
    out = [f"\nrun-to-run: this run ({s['host']['date']}) / other run ({o['host']['date']}), per variant:"]
    cs, co = s["calibration"], o["calibration"]
    out.append(f"  calibration start {r3(ratio(cs.get('start_ms'), co.get('start_ms')))}, end {r3(ratio(cs.get('end_ms'), co.get('end_ms')))}")
    worst = 0.0
    other = {v["name"]: v for v in o["variants"]}
    for v in s["variants"]:
        w = other.get(v["name"])
        if w is None:
            out.append(f"  {v['name']}: not in the other run")
            continue
        pairs = [(f"{p}.{k}", v[p][k], w[p][k]) for p, k in RATIO_KEYS + [("rate", "max_ms")]]
        pairs += [(f"rate.stages.{n}", v["rate"]["stages_ms"].get(n), w["rate"]["stages_ms"].get(n)) for n in s["stage_names"]]
        rs = [(k, ratio(a, b)) for k, a, b in pairs]
        worst = max([worst] + [abs(x - 1) for k, x in rs if x is not None and k != "rate.max_ms" and not k.startswith("rate.stages.pose")])
        out.append(
            f"  {v['name']}: "
            + ", ".join(f"{k} {r3(x)}" for k, x in rs)
            + f"; misses {v['rate']['deadline_misses']} vs {w['rate']['deadline_misses']}, drops {v['rate']['dropped']} vs {w['rate']['dropped']}"
        )
    out.append(f"  largest difference (frames/s, means, p99, stages other than pose): {worst * 100:.2f} %")
    return "\n".join(out)


def markdown(s, label):
    h = s["host"]
    names = s["stage_names"]
    rate = f"{h['rate_hz']:g}"
    frames = sent_per_round(s, "rate", 60 * h["repeat"])
    lines = [f"<!-- bench:{label} -->", f"<!-- generated by cross/bench_report.py from the log of this run; rerun it to regenerate -->"]
    lines += [f"- {x}" for x in header_lines(s)]
    lines.append("")
    lines.append(
        f"| variant (bundle, config) | lockstep frames/s (per round) | lockstep mean / p99 ms | {rate} frames/s, {frames:,} frames a round: mean / p99 / max ms "
        f"| **misses** per round | drops | stage means ms ({' / '.join(names)}) | navd CPU | ratio to first: lockstep frames/s, lockstep mean, {rate}/s mean, {rate}/s p99 |"
    )
    lines.append("|---|---|---|---|---|---:|---|---:|---|")
    for v in s["variants"]:
        lk, rt, rr = v["lockstep"], v["rate"], v["ratio_to_first"]
        lines.append(
            f"| {v['name']} (`{v['bundle']}`, `{v['config']}`) "
            f"| {f(lk['frames_per_s'], 2)} ({' / '.join(f(x, 2) for x in lk['frames_per_s_rounds'])}) "
            f"| {f(lk['mean_ms'])} / {f(lk['p99_ms'])} "
            f"| {f(rt['mean_ms'])} / {f(rt['p99_ms'])} / {f(rt['max_ms'])} "
            f"| **{' / '.join(str(x) for x in rt['deadline_misses_rounds'])}** "
            f"| {rt['dropped']} "
            f"| {' / '.join(f(rt['stages_ms'].get(n)) for n in names)} "
            f"| {f(v['navd_cpu_pct']['rate'], 0)} % "
            f"| {' / '.join(r3(rr[f'{p}.{k}']) for p, k in RATIO_KEYS)} |"
        )
    nets = [(v["name"], v["net_alone_ms"]) for v in s["variants"] if v["net_alone_ms"]]
    if nets:
        lines.append("")
        lines.append(
            "One net alone (tract, one core, 20 runs), ms: "
            + "; ".join(f"{n}: " + ", ".join(f"{k.split('.')[0]} {x:.1f}" for k, x in d.items()) for n, d in nets)
            + "."
        )
    if s["failures"] or not s["complete"]:
        lines.append("")
        lines.append("**Incomplete run:** " + "; ".join(s["failures"] or ["not every variant has every round"]))
    lines.append(f"<!-- /bench:{label} -->")
    return "\n".join(lines)


def put_docs(path, label, block):
    p = Path(path)
    text = p.read_text()
    pat = re.compile(rf"<!-- bench:{re.escape(label)} -->.*?<!-- /bench:{re.escape(label)} -->", re.S)
    if not pat.search(text):
        raise SystemExit(f"{path} has no '<!-- bench:{label} -->' ... '<!-- /bench:{label} -->' markers: add them where the table goes")
    p.write_text(pat.sub(lambda _: block, text, count=1))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("source", help="the bench's log, or a bench.json")
    ap.add_argument("--json", help="write bench.json here")
    ap.add_argument("--compare", help="another run's log or bench.json: run-to-run differences")
    ap.add_argument("--docs", help="a markdown file with <!-- bench:LABEL --> markers")
    ap.add_argument("--label", help="the markers' label (with --docs)")
    a = ap.parse_args()
    s = load(a.source)
    if a.json:
        Path(a.json).write_text(json.dumps(s, indent=1) + "\n")
    print(text_report(s))
    if a.compare:
        print(compare(s, load(a.compare)))
    if a.docs:
        if not a.label:
            raise SystemExit("--docs needs --label")
        put_docs(a.docs, a.label, markdown(s, a.label))
        print(f"\nwrote the '{a.label}' table into {a.docs}")
    return 0 if s["complete"] else 1


if __name__ == "__main__":
    sys.exit(main())
