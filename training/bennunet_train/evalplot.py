"""Plots of `bennunet eval`'s per-frame CSV: position and roll error over latitude and
longitude, error histograms, the sector confusion matrix, and where the error lives
(median error and sector top-1 against the phase angle, the range and the distance to a
sector border, the bins of `bennunet eval`'s breakdown.txt). `python -m bennunet_train plot-eval out/eval/eval.csv [--out DIR]`."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


def read(path: Path) -> dict[str, list[dict]]:
    by: dict[str, list[dict]] = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            by.setdefault(r["variant"], []).append(r)
    if not by:
        raise SystemExit(f"{path}: no rows; run `bennunet eval` first")
    return by


def col(rows, k):
    return np.array([float(r[k]) for r in rows])


def plot(variant: str, rows: list[dict], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    posed = [r for r in rows if r["status"] in ("ok", "low_confidence")]
    paths = []
    if posed:
        lat, lon = col(posed, "lat_deg"), col(posed, "lon_deg")
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
        for ax, k, label in ((axes[0], "position_err_pct", "position error, % of range"), (axes[1], "roll_err_deg", "roll error, deg")):
            v = col(posed, k)
            sc = ax.scatter(lon, lat, c=v, s=8, cmap="viridis", vmin=0, vmax=np.percentile(v, 95))
            fig.colorbar(sc, ax=ax, label=label)
            for x in range(0, 361, 45):
                ax.axvline(x, color="grey", lw=0.5)
            for y in (-45, 0, 45):
                ax.axhline(y, color="grey", lw=0.5)
            ax.set_xlabel("longitude, deg"), ax.set_ylabel("latitude, deg"), ax.set_xlim(0, 360), ax.set_ylim(-90, 90)
            ax.set_title(f"{variant}: {label} (sector grid)")
        fig.tight_layout()
        p = out / f"{variant}_error_map.png"
        fig.savefig(p, dpi=80), plt.close(fig), paths.append(p)

        fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
        for ax, k, label in ((axes[0], "position_err_pct", "position error, % of range"), (axes[1], "roll_err_deg", "roll error, deg"),
                             (axes[2], "shift_err_px", "shift error, px")):
            v = col(posed, k)
            ax.hist(v, bins=40, color="tab:blue")
            ax.axvline(np.median(v), color="k", ls="--", label=f"median {np.median(v):.3g}")
            ax.axvline(np.percentile(v, 95), color="r", ls=":", label=f"p95 {np.percentile(v, 95):.3g}")
            ax.set_xlabel(label), ax.legend()
        fig.suptitle(f"{variant}: error histograms ({len(posed)} frames with a pose)")
        fig.tight_layout()
        p = out / f"{variant}_error_hist.png"
        fig.savefig(p, dpi=80), plt.close(fig), paths.append(p)

    p = where_plot(variant, rows, out)
    if p:
        paths.append(p)

    cm = np.zeros((32, 32))
    for r in rows:
        if r["status"] in ("ok", "low_confidence"):
            cm[int(r["true_sector"]), int(r["sector"])] += 1
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    norm = cm / np.maximum(cm.sum(axis=1, keepdims=True), 1)
    im = ax.imshow(norm, cmap="magma", vmin=0, vmax=1)
    fig.colorbar(im, ax=ax, label="fraction of the true sector's frames")
    ax.set_xlabel("predicted sector"), ax.set_ylabel("true sector")
    acc = np.trace(cm) / max(cm.sum(), 1)
    ax.set_title(f"{variant}: sector confusion (top-1 {acc:.3f})")
    fig.tight_layout()
    p = out / f"{variant}_confusion.png"
    fig.savefig(p, dpi=80), plt.close(fig), paths.append(p)
    return paths


# The bins of eval::Axis (src/eval/mod.rs); the range in quartiles of the set's own band.
PHASE_EDGES = [0, 30, 60, 90, 120, 180]
BORDER_EDGES = [0, 2, 5, 10, 15, 25]


def binned(x, err, ok, edges, posed=None):
    """(centre, median error, top-1, frames) per bin [lo, hi), as `bennunet eval`'s
    breakdown counts them: top-1 over every frame of the bin (`ok`: posed and the right
    sector), the error over the posed ones (`posed`, default all)."""
    posed = np.ones(len(x), dtype=bool) if posed is None else posed
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (x >= lo) & (x < hi)
        if (m & posed).any():
            out.append(((lo + hi) / 2, float(np.median(err[m & posed])), float(ok[m].mean()), int(m.sum())))
    return out


def where_plot(variant: str, rows: list[dict], out: Path):
    """Median position error (left axis) and sector top-1 (right) against the phase
    angle, the range and the distance to a sector border; None for CSVs without the
    breakdown's columns (written before it) or without posed frames."""
    rows = [r for r in rows if r.get("border_deg") not in (None, "")]
    posed = np.array([r["status"] in ("ok", "low_confidence") for r in rows], dtype=bool)
    if not posed.any():
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    err = col(rows, "position_err_pct")
    ok = posed & np.array([r["true_sector"] == r["sector"] for r in rows])
    rng_km = col(rows, "range_m") / 1000
    axes_def = [("range, km", rng_km, list(np.quantile(rng_km, [0, 0.25, 0.5, 0.75])) + [rng_km.max() + 1e-9]),
                ("distance to a sector border, deg", col(rows, "border_deg"), BORDER_EDGES)]
    if all(r["phase_deg"] != "" for r in rows):
        axes_def.insert(0, ("phase angle, deg", col(rows, "phase_deg"), PHASE_EDGES))
    fig, axes = plt.subplots(1, len(axes_def), figsize=(5 * len(axes_def), 3.8))
    for ax, (label, x, edges) in zip(np.atleast_1d(axes), axes_def):
        b = binned(x, err, ok, edges, posed)
        c = [v[0] for v in b]
        ax.plot(c, [v[1] for v in b], "o-", color="tab:red", label="median position error")
        for ci, v in zip(c, b):
            ax.annotate(str(v[3]), (ci, v[1]), textcoords="offset points", xytext=(0, 6), ha="center", fontsize=7)
        ax.set_xlabel(label), ax.set_ylabel("median position error, % of range", color="tab:red"), ax.grid(alpha=0.3)
        ax2 = ax.twinx()
        ax2.plot(c, [v[2] for v in b], "s--", color="tab:blue")
        ax2.set_ylim(0, 1), ax2.set_ylabel("sector top-1", color="tab:blue")
    fig.suptitle(f"{variant}: where the error lives (numbers: frames per bin)")
    fig.tight_layout()
    p = out / f"{variant}_where.png"
    fig.savefig(p, dpi=80), plt.close(fig)
    return p


def main(argv=None):
    ap = argparse.ArgumentParser(prog="bennunet-plot-eval", description=__doc__.splitlines()[0])
    ap.add_argument("csv", type=Path)
    ap.add_argument("--out", type=Path, help="default: the CSV's directory")
    a = ap.parse_args(argv)
    out = a.out or a.csv.parent
    out.mkdir(parents=True, exist_ok=True)
    for variant, rows in read(a.csv).items():
        if len(rows) < 10:
            print(f"{variant}: {len(rows)} frames, listed in the table, not plotted")
            continue
        for p in plot(variant, rows, out):
            print(p)


if __name__ == "__main__":
    main()
