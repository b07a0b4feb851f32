"""Plots of `bennunet refine`'s refine.csv: the error before and after each refinement,
the basin of convergence (how often a start that far off ends within 1 % of range) and
the match score against the final error, where the convergence threshold separates
right from wrong answers. `python -m bennunet_train plot-refine out/refine/refine.csv`.
With `--labels <set>/labels.csv` it also prints, per start, how much of its start's
error a converged answer keeps along the line of sight and across it."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


def read(path: Path) -> dict[str, dict[str, np.ndarray]]:
    by: dict[str, list[dict]] = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            by.setdefault(r["start"], []).append(r)
    if not by:
        raise SystemExit(f"{path}: no rows; run `bennunet refine` first")
    keys = ("start_err_pct", "err_pct", "ncc", "converged")
    return {s: {k: np.array([float(r[k]) for r in rows]) for k in keys} for s, rows in by.items()}


def basin(by: dict[str, dict[str, np.ndarray]]) -> list[tuple[float, float, float]]:
    """(start error %, fraction within 1 %, fraction converged) of the truth+P% starts,
    by P."""
    out = []
    for s, v in by.items():
        if s.startswith("truth+"):
            p = float(s[len("truth+"):].split("%")[0])
            out.append((p, float((v["err_pct"] <= 1.0).mean()), float(v["converged"].mean())))
    return sorted(out)


def by_direction(path: Path, labels: Path) -> list[dict]:
    """Per start offset (the rows' `start_err_pct`, so runs that named two offsets alike
    still split), over the converged answers: their count of all, the median |error| along
    the truth's line of sight and across it (% of range), and the least-squares slope of
    the answer's error on its start's error in each direction (0: the frame decides where
    the answer ends, 1: it stays at its start), and in metres the mean and rms error along
    the line of sight and the rms per axis across it (what a filter's covariance of these
    answers should say)."""
    with open(labels, newline="") as f:
        truth = {r["file"]: np.array([float(r[k]) for k in ("x_m", "y_m", "z_m")]) for r in csv.DictReader(f)}
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["start"] != "estimator"]
    if rows and "start_x_m" not in rows[0]:
        raise SystemExit(f"{path}: no start_x_m column; rerun `bennunet refine` (since 2026-12-24 refine.csv carries each start)")
    missing = sorted({r["file"] for r in rows} - truth.keys())
    if missing:
        raise SystemExit(f"{labels}: no label for {missing[0]} (and {len(missing) - 1} more) of {path}; pass the labels of the set refined")
    out = []
    for pct in sorted({round(float(r["start_err_pct"]), 4) for r in rows}):
        all_ = [r for r in rows if round(float(r["start_err_pct"]), 4) == pct]
        conv = [r for r in all_ if r["converged"] == "1"]
        row = {"start_pct": pct, "frames": len(all_), "converged": len(conv)}
        if conv:
            t = np.array([truth[r["file"]] for r in conv])
            a = np.array([[float(r[k]) for k in ("x_m", "y_m", "z_m")] for r in conv]) - t
            st = np.array([[float(r[k]) for k in ("start_x_m", "start_y_m", "start_z_m")] for r in conv]) - t
            rng = np.linalg.norm(t, axis=1)
            u = t / rng[:, None]

            def split(e):
                al = (e * u).sum(1)
                return al / rng * 100, (e - al[:, None] * u) / rng[:, None] * 100

            (a_al, a_ac), (s_al, s_ac) = split(a), split(st)
            al_m = (a * u).sum(1)
            ac_m = a - al_m[:, None] * u
            row |= {
                "along_mean_m": float(al_m.mean()),
                "along_rms_m": float(np.sqrt((al_m**2).mean())),
                "across_rms_m": float(np.sqrt((ac_m**2).sum(1).mean() / 2)),
                "along_median_pct": float(np.median(np.abs(a_al))),
                "across_median_pct": float(np.median(np.linalg.norm(a_ac, axis=1))),
                "slope_along": float((a_al * s_al).sum() / max((s_al**2).sum(), 1e-300)),
                "slope_across": float((a_ac * s_ac).sum() / max((s_ac**2).sum(), 1e-300)),
            }
        out.append(row)
    return out


def plot(path: Path, out: Path, min_ncc: float | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by = read(path)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.3))
    for s, v in by.items():
        axes[0].scatter(np.maximum(v["start_err_pct"], 1e-3), np.maximum(v["err_pct"], 1e-3), s=10, label=s)
    lim = [1e-2, 300]
    axes[0].plot(lim, lim, "k:", lw=0.8)
    axes[0].axhline(1.0, color="g", lw=0.8, ls="--")
    axes[0].set_xscale("log"), axes[0].set_yscale("log"), axes[0].set_xlim(*lim), axes[0].set_ylim(*lim)
    axes[0].set_xlabel("start error, % of range"), axes[0].set_ylabel("refined error, % of range"), axes[0].legend(fontsize=7)
    axes[0].set_title("before and after (dotted: no change; dashed: 1 %)")
    b = basin(by)
    if b:
        axes[1].plot([x[0] for x in b], [x[1] for x in b], "o-", label="ends within 1 % of range")
        axes[1].plot([x[0] for x in b], [x[2] for x in b], "s--", label="declared converged")
        axes[1].set_ylim(0, 1.02), axes[1].legend(fontsize=8)
    axes[1].set_xlabel("start: truth moved by, % of range"), axes[1].set_ylabel("fraction of frames")
    axes[1].set_title("basin of convergence"), axes[1].grid(alpha=0.3)
    for s, v in by.items():
        axes[2].scatter(v["ncc"], np.maximum(v["err_pct"], 1e-3), s=10, label=s)
    if min_ncc is not None:
        axes[2].axvline(min_ncc, color="r", lw=0.8, label=f"min_ncc {min_ncc}")
    axes[2].axhline(5.0, color="k", lw=0.8, ls=":")
    axes[2].set_yscale("log"), axes[2].set_xlabel("final match (NCC)"), axes[2].set_ylabel("refined error, % of range")
    axes[2].set_title("match against error (dotted: 5 %)"), axes[2].legend(fontsize=7)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    p = out / "refine.png"
    fig.savefig(p, dpi=80)
    plt.close(fig)
    return p


def main(argv=None):
    ap = argparse.ArgumentParser(prog="bennunet-plot-refine", description=__doc__.splitlines()[0])
    ap.add_argument("csv", type=Path)
    ap.add_argument("--out", type=Path, help="default: the CSV's directory")
    ap.add_argument("--min-ncc", type=float, help="draw the convergence threshold ([refine] min_ncc)")
    ap.add_argument("--labels", type=Path, help="the refined set's labels.csv: also print what a converged answer keeps of its start, by direction")
    a = ap.parse_args(argv)
    if a.labels:
        print("start %  converged  median |error| % along / across  slope on the start along / across  along mean / rms m  across rms per axis m")
        for r in by_direction(a.csv, a.labels):
            if r["converged"]:
                print(f"{r['start_pct']:7.4g}  {r['converged']:3d} of {r['frames']:3d}  {r['along_median_pct']:.4f} / {r['across_median_pct']:.4f}"
                      f"  {r['slope_along']:+.2f} / {r['slope_across']:+.2f}  {r['along_mean_m']:+.2f} / {r['along_rms_m']:.2f}  {r['across_rms_m']:.2f}")
            else:
                print(f"{r['start_pct']:7.4g}    0 of {r['frames']:3d}  -")
    print(plot(a.csv, a.out or a.csv.parent, a.min_ncc))


if __name__ == "__main__":
    main()
