"""docs/results.md from the experiments' results (config/experiments/*.toml run by
`experiment`), the bundle's manifest and `bennunet eval` output: every number and plot in
the report comes from those files; rerun `results` after any experiment.

    training/py -m bennunet_train results config/experiments --root data/experiments --out docs/results.md
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import platform
import re
import shutil
import tomllib
from pathlib import Path

from .experiment import load

COLUMNS = {  # per role: (key in the test metrics, header, format)
    "shift": [("mae_px", "MAE px", ".2f"), ("p95_px", "p95 px", ".1f"), ("mae_deg", "MAE deg", ".3f")],
    "sector": [("top1", "top-1", ".3f")],
    "sector_td": [("top1", "top-1", ".3f")],
    "position": [("median_m", "median m", ".0f"), ("p95_m", "p95 m", ".0f"), ("median_pct", "median % range", ".2f"), ("p95_pct", "p95 % range", ".2f")],
    "roll": [("median_deg", "median deg", ".1f"), ("p95_deg", "p95 deg", ".1f")],
}


def experiment_order(path: Path) -> tuple:
    """e2_x before e10_y: by the number after the leading "e", then by name."""
    m = re.match(r"e(\d+)", path.stem)
    return (int(m.group(1)) if m else 10**9, path.stem)


def role_of(net: str) -> str:
    return tomllib.loads(Path(net).read_text())["role"]


def verdict(exp: dict, value: float | None) -> str:
    t = exp.get("target_value")
    if t is None or value is None:
        return ""
    ok = value <= t if exp.get("better", "lower") == "lower" else value >= t
    return "met" if ok else "**not met**"


def plot_train(exp: dict, results: dict, img: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arms = [a for a in exp["arms"] if a["slug"] in results]
    if not arms:
        return None
    metric = exp["metric"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.2))
    for a in arms:
        r = results[a["slug"]]
        p = Path(r["curves"])
        if p.exists():
            rows = list(csv.DictReader(p.open()))
            key = next((k for k in (f"val_{metric}", f"val_{metric.replace('_pct', '_m')}", "val_loss") if rows and k in rows[0]), None)
            if key:
                ax1.plot([int(x["epoch"]) for x in rows], [float(x[key]) for x in rows], marker=".", label=a["label"])
                ax1.set_ylabel(key.replace("_", " "))
    ax1.set_xlabel("epoch")
    ax1.set_title("validation curves")
    ax1.legend(fontsize=7)
    labels, vals = [], []
    for a in arms:
        for set_name, t in results[a["slug"]]["test"].items():
            if metric in t:
                labels.append(a["label"] if set_name == results[a["slug"]]["dataset"] else f"{a['label']} -> {set_name.split(exp['name'] + '_')[-1]}")
                vals.append(t[metric])
    ax2.barh(range(len(vals)), vals, color="tab:blue")
    ax2.set_yticks(range(len(vals)), labels, fontsize=7)
    ax2.invert_yaxis()
    ax2.set_xlabel(f"test {metric}")
    if exp.get("target_value") is not None:
        ax2.axvline(exp["target_value"], color="tab:red", ls="--", label="target")
        ax2.legend(fontsize=7)
    ax2.set_title("held-out test split")
    fig.suptitle(exp["title"], fontsize=10)
    fig.tight_layout()
    out = img / f"results_{exp['name']}.png"
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def plot_sector_errors(exp: dict, results: dict, img: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arms = [a for a in exp["arms"] if a["slug"] in results]
    fig, axes = plt.subplots(1, len(arms), figsize=(5 * len(arms), 3.2), squeeze=False)
    for ax, a in zip(axes[0], arms):
        r = results[a["slug"]]
        e = r["test"][r["dataset"]].get("errors", [])
        ok = [(o, la) for la, o, c in e if c]
        bad = [(o, la) for la, o, c in e if not c]
        if bad:
            ax.scatter(*zip(*bad), s=4, c="tab:red", label="wrong sector")
        if ok:
            ax.scatter(*zip(*ok), s=4, c="tab:green", label="right sector")
        for x in range(0, 361, 45):
            ax.axvline(x, c="0.7", lw=0.5)
        for y in (-45, 0, 45):
            ax.axhline(y, c="0.7", lw=0.5)
        ax.set_xlim(0, 360)
        ax.set_ylim(-90, 90)
        ax.set_xlabel("longitude deg")
        ax.set_ylabel("latitude deg")
        ax.set_title(a["label"], fontsize=8)
        ax.legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    out = img / f"results_{exp['name']}_errors.png"
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def section_train(exp: dict, results: dict, img: Path, rel: str, summary: list) -> list[str]:
    lines = []
    arms = [a for a in exp["arms"] if a["slug"] in results]
    missing = [a["label"] for a in exp["arms"] if a["slug"] not in results]
    if not arms:
        return [f"Not run yet: `training/py -m bennunet_train experiment {exp['path']}`.", ""]
    role = role_of(arms[0]["net"])
    roles = {role_of(a["net"]) for a in arms}
    cols = COLUMNS[role] if len(roles) == 1 else [("top1", "top-1", ".3f")] if roles <= {"sector", "sector_td"} else COLUMNS[role]
    lines.append("| arm | test set | train images | best epoch | MACs | " + " | ".join(c[1] for c in cols) + " |")
    lines.append("|---|---|---:|---:|---:|" + "---:|" * len(cols))
    best = None
    for a in arms:
        r = results[a["slug"]]
        for set_name, t in r["test"].items():
            vals = " | ".join(format(t[k], f) if k in t else "" for k, _, f in cols)
            lines.append(f"| {a['label']} | {set_name} ({t['images']}) | {r['train_images']} | {r['best_epoch']} | {r['macs'] / 1e6:.1f} M | {vals} |")
            v = t.get(exp["metric"])
            if v is not None and set_name == r["dataset"]:
                better = exp.get("better", "lower") == "lower"
                best = v if best is None or (v < best if better else v > best) else best
    lines.append("")
    summary.append((exp["title"], exp.get("target", ""), f"{exp['metric']} {best:.3g}" if best is not None else "not run", verdict(exp, best) or "(no single figure)"))
    if exp.get("target"):
        if best is not None and exp.get("target_value") is not None:
            lines.append(f"Target: {exp['target']}; best arm {exp['metric']} = {best:.3g}: {verdict(exp, best)}.")
        else:
            lines.append(f"Target: {exp['target']} (compare the rows).")
        lines.append("")
    if missing:
        lines.append(f"Arms not run yet: {', '.join(missing)}.")
        lines.append("")
    p = plot_train(exp, results, img)
    if p:
        lines.append(f"![{exp['name']}]({rel}/{p.name})")
        lines.append("")
    if roles & {"sector", "sector_td"}:
        p = plot_sector_errors(exp, results, img)
        if p:
            lines.append(f"Where the test frames' sectors are right and wrong (camera latitude/longitude; grey lines: sector borders):")
            lines.append("")
            lines.append(f"![{exp['name']} errors]({rel}/{p.name})")
            lines.append("")
    return lines


def section_bundle(exp: dict, summary: list) -> list[str]:
    d = Path(exp["bundle"])
    m = tomllib.loads((d / "manifest.toml").read_text())
    lines = ["| net | role | int8 kB | float kB | ratio | metric | float | int8 | change |", "|---|---|---:|---:|---:|---|---:|---:|---:|"]
    worst = 0.0
    tot_i = tot_f = 0
    for n in m["net"]:
        fi = (d / n["file"]).stat().st_size
        ff = (d / n["float_file"]).stat().st_size if n.get("float_file") and (d / n["float_file"]).exists() else None
        tot_i += fi
        tot_f += ff or 0
        mt = n.get("metrics", {})
        have = {k.split("_", 1)[1] for k in mt if k.startswith("float_") and f"int8_{k.split('_', 1)[1]}" in mt}
        keys = [k for k in ("median_m", "mae_px", "median_deg", "top1") if k in have] or sorted(have)
        for k in keys[:1]:
            f, q = mt[f"float_{k}"], mt[f"int8_{k}"]
            ch = (q - f) / abs(f) * 100 if f else 0.0
            if k != "top1":
                worst = max(worst, ch)
            lines.append(f"| {n['name']} | {n['role']} | {fi / 1e3:.0f} | {ff / 1e3 if ff else float('nan'):.0f} | {ff / fi if ff else float('nan'):.2f} | {k} | {f:.4g} | {q:.4g} | {ch:+.1f} % |")
        if not keys:
            lines.append(f"| {n['name']} | {n['role']} | {fi / 1e3:.0f} | {ff / 1e3 if ff else float('nan'):.0f} | | ({n['quantization']}) | | | |")
    summary.append((exp["title"], exp.get("target", ""), f"worst int8 change {worst:+.1f} %", "met" if worst <= 5 else "**not met**"))
    lines += ["", f"Bundle: {len(m['net'])} nets, {tot_i / 1e6:.2f} MB flown (int8), float twins {tot_f / 1e6:.2f} MB ({tot_f / max(tot_i, 1):.2f}x); "
              f"largest int8 loss on an error metric {worst:+.1f} % (target: within 5 %: {'met' if worst <= 5 else '**not met**'}).", ""]
    return lines


def int8_synthetic(summary: dict) -> list[dict]:
    """The int8 rows of an eval summary's synthetic sets (everything but the real frames)."""
    return [v for k, vs in summary.items() if k != "real" for n, v in vs if n == "int8"]


def section_levers(exp: dict, results: dict, img: Path, rel: str, summary: list) -> list[str]:
    """Experiment kind `levers` (bennunet_train.levers): one row per lever, and the
    position error against the phase angle, where the levers differ most."""
    if not results:
        return [f"Not run yet: `training/py -m bennunet_train experiment {exp['path']}`.", ""]
    rows = [(slug, r) for slug, r in results.items()]
    from .levers import arm_rows, dataset_names

    sets = dataset_names(exp)
    lines = [f"Data set{'s' if len(sets) > 1 else ''} {', '.join(f'`{d}`' for d in sets)} (made from `{exp['spec']}`), held-out test split"
             f"{'s together' if len(sets) > 1 else ''} ({rows[0][1]['test']['frames']} frames); "
             f"{exp.get('arms_note', 'one shared compact net (width 8, 112 px) per lever, trained for the same epochs on the same frames')}.", "",
             *arm_rows([r for _, r in rows])]
    lines.append("")
    base = rows[0][1]["test"]["position_median_pct"]
    best = min(rows[1:], key=lambda x: x[1]["test"]["position_median_pct"], default=None)
    if best:
        b = best[1]["test"]["position_median_pct"]
        summary.append((exp["title"], exp.get("target", ""), f"{best[1]['label']}: median {b:.1f} % vs {base:.1f} % ({rows[0][1]['label']})", "met" if b < base else "**not met**"))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.2))
    edges = np.arange(0, 150, 20)
    for _, r in rows:
        e, ph = np.array(r["test"]["errors_pct"]), np.array(r["test"]["phase_deg"])
        ax1.plot(np.sort(e), np.linspace(0, 1, len(e)), label=r["label"])
        med = [np.median(e[(ph >= lo) & (ph < lo + 20)]) if ((ph >= lo) & (ph < lo + 20)).any() else np.nan for lo in edges]
        ax2.plot(edges + 10, med, marker="o", label=r["label"])
    ax1.set_xscale("log"), ax1.set_xlabel("position error, % of range"), ax1.set_ylabel("fraction of test frames"), ax1.grid(alpha=0.3)
    ax2.set_xlabel("phase angle, deg"), ax2.set_ylabel("median position error, % of range"), ax2.grid(alpha=0.3), ax2.legend(fontsize=8)
    fig.suptitle(exp["title"])
    fig.tight_layout()
    out = img / f"results_{exp['name']}.png"
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return lines + [f"![{exp['name']}]({rel}/{out.name})", ""]


def section_eval(exp: dict, results: dict, img: Path, rel: str, summary: list) -> list[str]:
    if not results:
        return [f"Not run yet: `training/py -m bennunet_train experiment {exp['path']}`.", ""]
    s = results["summary"]
    syn = int8_synthetic(s)
    real = [r for r in s.get("real", []) if r["variant"] == "int8"]
    versus = Path(exp.get("_root", "data/experiments")) / exp.get("versus", "-") / "results.json"
    if exp.get("versus") and syn and versus.exists():
        o = json.loads(versus.read_text())["summary"]
        theirs = int8_synthetic(o)
        if theirs:
            a, b = syn[0]["position_pct"][0], theirs[0]["position_pct"][0]
            summary.append((exp["title"], exp.get("target", ""), f"synthetic median {a:.1f} % of range here vs {b:.1f} % in {exp['versus']} (int8)",
                            "met" if ((b < a) if exp.get("lower", "this") == "versus" else (a < b)) else "**not met**"))
    elif syn and real:
        worse = real[0]["position_err_pct"] > syn[0]["position_pct"][0]
        summary.append((exp["title"], exp.get("target", ""), f"real {real[0]['position_err_pct']:.1f} % vs synthetic median {syn[0]['position_pct'][0]:.1f} % of range",
                        "**not met** (real worse)" if worse else "met (on this one frame; both far from the accuracy targets)"))
    lines = [f"Command: `{results['command']}`", ""]
    lines += ["| frames | variant | n | position median / p95 m | % range median / p95 | roll median deg | shift error px (mean length of the error vector) | sector top-1 |", "|---|---|---:|---|---|---:|---:|---:|"]
    for set_name, variants in s.items():
        if set_name == "real":
            continue
        for name, v in variants:
            lines.append(f"| synthetic test ({Path(set_name).name}) | {name} | {v['frames']} | {v['position_m'][0]:.0f} / {v['position_m'][1]:.0f} | "
                         f"{v['position_pct'][0]:.1f} / {v['position_pct'][1]:.1f} | {v['roll_deg'][0]:.1f} | {v['shift_mae_px']:.1f} | {v['sector_top1']:.3f} |")
    for r in s.get("real", []):
        lines.append(f"| real: {r['frame']} | {r['variant']} | 1 | {r['position_err_m']:.0f} | {r['position_err_pct']:.1f} | {r['roll_err_deg']:.1f} | {r['shift_err_px']:.1f} | "
                     f"{int(r['sector'] == r['true_sector'])} (sector {r['sector']}, true {r['true_sector']}) |")
    lines.append("")
    for r in s.get("real", []):
        if r["variant"] == "int8" and r.get("note"):
            lines += [f"{r['frame']}: {r['note']}", ""]
    ev = Path(results.get("eval_dir", ""))
    for p in sorted(ev.glob("deshift_*_int8.png")) if ev.is_dir() else []:
        dst = img / f"results_{exp['name']}_{p.name}"
        shutil.copyfile(p, dst)
        lines += ["The de-shift on the real frame (the paper's Fig. 8): left, the frame with a cross where the shift net puts the target centre; "
                  "right, the de-shifted frame the sector and regressor nets see (int8 bundle):", "", f"![de-shift]({rel}/{dst.name})", ""]
    return lines


def main(argv=None):
    p = argparse.ArgumentParser(prog="bennunet-results", description="Write docs/results.md from the experiments' results.")
    p.add_argument("experiments", type=Path, nargs="?", default=Path("config/experiments"), help="a directory of experiment configs, or one config")
    p.add_argument("--root", type=Path, default=Path("data/experiments"))
    p.add_argument("--out", type=Path, default=Path("docs/results.md"))
    a = p.parse_args(argv)
    img = a.out.parent / "img"
    img.mkdir(parents=True, exist_ok=True)
    rel = "img"
    lines = ["# Results: the paper's experiments, reproduced", "",
             f"Written by `training/py -m bennunet_train results {a.experiments} --root {a.root} --out {a.out}` "
             f"on {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC ({platform.machine()}, {platform.node() or 'host'}) from the "
             "experiments' result files; nothing below is typed in by hand. Each experiment is one config "
             f"({'this one' if a.experiments.is_file() else f'under `{a.experiments}/`'}) and one resumable command (data sets, training, test scores): "
             "`training/py -m bennunet_train experiment CONFIG`. Test figures are on each set's held-out test split "
             "(own seed, never trained or validated on).", ""]
    head = len(lines)
    summary: list[tuple[str, str, str, str]] = []  # (experiment, target, ours, verdict)
    # a directory of experiment configs, or one config (a page of its own)
    paths = [a.experiments] if a.experiments.is_file() else sorted(a.experiments.glob("*.toml"), key=experiment_order)
    for path in paths:
        exp = load(path)
        exp["_root"] = str(a.root)
        res_path = a.root / exp["name"] / "results.json"
        results = json.loads(res_path.read_text()) if res_path.exists() else {}
        lines += [f"## {exp['title']}", "", f"Config: `{path}`; command: `training/py -m bennunet_train experiment {path}`.", "",
                  f"The paper: {exp.get('paper', '-')}", ""]
        kind = exp.get("kind", "train")
        if kind == "bundle":
            lines += section_bundle(exp, summary)
        elif kind == "eval":
            lines += section_eval(exp, results, img, rel, summary)
        elif kind == "levers":
            lines += section_levers(exp, results, img, rel, summary)
        else:
            lines += section_train(exp, results, img, rel, summary)
        notes = exp.get("notes")
        if notes:
            lines += [notes, ""]
    table = ["## Summary: where we stand", "", "| experiment | target | ours (best arm, held-out test) | verdict |", "|---|---|---|---|"]
    table += [f"| {t} | {g} | {o} | {v} |" for t, g, o, v in summary] + [""]
    lines[head:head] = table
    a.out.write_text("\n".join(lines))
    print(a.out)
