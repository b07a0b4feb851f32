"""One bundle at each onboard assumption level, side by side: sector top-1 and the
position median / p95 (% of range) per set from the summary.json of several `bennunet
eval` runs over the same sets (docs/models.md "The attitude known"), as a table and a bar
chart. `python -m bennunet_train plot-levels out/s48/none out/s48/full_0.002 [--out FILE]`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

# keys of summary.json that are not a set's own figures
NOT_SETS = ("real", "onboard", "navd_config", "set")


def level(summary: dict, run: Path) -> str:
    """The assumption level a run was made at (its `onboard` record), else the run's name."""
    o = summary.get("onboard")
    if not o:
        return run.name
    parts = []
    if o.get("roll_prior_sigma_deg") is not None:
        parts.append(f"roll {o['roll_prior_sigma_deg']:g} deg")
    if o.get("sun"):
        parts.append("Sun")
    use = o.get("attitude_use", "none")
    if use != "none" and o.get("attitude_sigma_deg") is not None:
        parts.append(f"{'pole' if use == 'pole' else 'attitude'} {o['attitude_sigma_deg']:g} deg")
    return " + ".join(parts) or "nothing known"


def figures(summary: dict, variant: str = "int8") -> dict[str, tuple[float, float, float]]:
    """Per set: (sector top-1, position median %, p95 %) of `variant`."""
    out = {}
    for key, value in summary.items():
        if key in NOT_SETS or " " in key or not isinstance(value, list):
            continue
        for name, s in value:
            if name == variant and s.get("position_pct"):
                out[key] = (s["sector_top1"], s["position_pct"][0], s["position_pct"][1])
    return out


def read(runs: list[Path]) -> list[tuple[str, dict[str, tuple[float, float, float]]]]:
    levels = []
    for run in runs:
        path = run / "summary.json" if run.is_dir() else run
        if not path.exists():
            raise SystemExit(f"{path}: no summary.json; run `bennunet eval ... --out {run}` first")
        summary = json.loads(path.read_text())
        levels.append((level(summary, run if run.is_dir() else run.parent), figures(summary)))
    return levels


def table(levels) -> str:
    sets = sorted({s for _, f in levels for s in f})
    lines = ["| level | " + " | ".join(Path(s).name for s in sets) + " |", "|---|" + "---|" * len(sets)]
    for name, f in levels:
        cells = [("%.3f / %.2f / %.1f" % f[s]) if s in f else "-" for s in sets]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(levels, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    sets = sorted({s for _, f in levels for s in f})
    x = np.arange(len(sets))
    w = 0.8 / max(len(levels), 1)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for k, (name, f) in enumerate(levels):
        top1 = [f[s][0] if s in f else np.nan for s in sets]
        med = [f[s][1] if s in f else np.nan for s in sets]
        axes[0].bar(x + k * w, top1, w, label=name)
        axes[1].bar(x + k * w, med, w, label=name)
    for ax, title in ((axes[0], "sector top-1"), (axes[1], "position error median, % of range")):
        ax.set_xticks(x + w * (len(levels) - 1) / 2, [Path(s).name for s in sets], rotation=20)
        ax.set_title(title)
    axes[0].axhline(0.9, color="grey", lw=0.8, ls="--")
    axes[1].axhline(5.0, color="grey", lw=0.8, ls="--")
    axes[1].set_yscale("log")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(levels), 3), fontsize=8)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(prog="bennunet-plot-levels", description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+", help="`bennunet eval` output directories (or their summary.json)")
    ap.add_argument("--out", type=Path, help="the chart (default: levels.png beside the first run)")
    a = ap.parse_args(argv)
    levels = read(a.runs)
    print(table(levels))
    out = a.out or (a.runs[0] if a.runs[0].is_dir() else a.runs[0].parent).parent / "levels.png"
    print(plot(levels, out))


if __name__ == "__main__":
    main()
