"""Plots of `bennunet replay`'s per-frame CSV: the trajectory (true and estimated
positions) and the errors and latency over the run.
`python -m bennunet_train plot-replay out/replay/replay.csv [--out DIR]`."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(prog="bennunet-plot-replay", description=__doc__.splitlines()[0])
    ap.add_argument("csv", type=Path)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    out = a.out or a.csv.parent
    rows = list(csv.DictReader(open(a.csv, newline="")))
    if not rows:
        raise SystemExit(f"{a.csv}: no rows; run `bennunet replay` first")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = lambda r, k: float(r[k]) if r.get(k) not in (None, "", "NaN", "nan") else np.nan  # noqa: E731
    ok = [r for r in rows if r["answered"] == "1" and r["status"] in ("0", "1")]
    idx = np.array([int(r["index"]) for r in ok])
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    for ax, (i, j, names) in zip(axes, ((0, 1, "xy"), (0, 2, "xz"))):
        k = ("x_m", "y_m", "z_m")
        t = ("true_x_m", "true_y_m", "true_z_m")
        ax.plot([f(r, t[i]) / 1e3 for r in rows], [f(r, t[j]) / 1e3 for r in rows], "k.-", ms=3, lw=0.5, label="true")
        ax.plot([f(r, k[i]) / 1e3 for r in ok], [f(r, k[j]) / 1e3 for r in ok], "r.", ms=4, label="estimated")
        ax.set_xlabel(f"{names[0]}, km"), ax.set_ylabel(f"{names[1]}, km"), ax.set_aspect("equal", "datalim"), ax.legend()
        ax.set_title(f"trajectory ({names}, body frame)")
    fig.tight_layout()
    p1 = out / "trajectory.png"
    fig.savefig(p1, dpi=80), plt.close(fig)
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    axes[0].plot(idx, [f(r, "position_err_m") for r in ok], ".", ms=3), axes[0].set_ylabel("position error, m")
    axes[1].plot(idx, [f(r, "roll_err_deg") for r in ok], ".", ms=3), axes[1].set_ylabel("roll error, deg")
    axes[2].plot([int(r["index"]) for r in rows if r["answered"] == "1"], [f(r, "total_us") / 1e3 for r in rows if r["answered"] == "1"], ".", ms=3)
    axes[2].set_ylabel("capture to pose, ms"), axes[2].set_xlabel("frame")
    fig.suptitle(f"{a.csv}: {len(ok)} of {len(rows)} frames with a pose")
    fig.tight_layout()
    p2 = out / "errors_over_time.png"
    fig.savefig(p2, dpi=80), plt.close(fig)
    print(p1)
    print(p2)


if __name__ == "__main__":
    main()
