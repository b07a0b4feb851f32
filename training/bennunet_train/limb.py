"""Lever 5 of issue "Accuracy", a classical candidate for the target centre: the limb's
extremes. For a sphere of radius r lit from the image-plane Sun direction u (the first two
components of the Sun direction in the camera frame, known onboard), the lit pixels reach
c.u + r along u (the sunlit limb) and c.t +- r across it (t perpendicular to u: the limb,
or a crescent's horns), so c.t is the middle of the extremes across, r half their spread
and c.u the extreme along u less r. Scored against the labels' centre on a set's test
split, beside the lit pixels' centroid; the shift net's error on the same frames is in
`bennunet eval`'s summary (shift error px).

    training/py -m bennunet_train limb-centre data/heldout/ho18_centred [SET ...] [--limit 300]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .levers import FrameSet


def limb_centres(fs: FrameSet) -> np.ndarray:
    """(N, 2) centres (x, y, px at the frame's size) from the lit mask's extremes; NaN where
    the mask is empty or the Sun is along the boresight."""
    s = fs.size
    c = (np.arange(s // 2) + 0.5) * 2
    xs, ys = np.meshgrid(c, c)
    out = np.full((len(fs), 2), np.nan)
    for i in range(len(fs)):
        u = fs.sun_cam[i, :2]
        m = fs.mask[i]
        if np.linalg.norm(u) < 1e-6 or not m.any():
            continue
        u = u / np.linalg.norm(u)
        t = np.array([-u[1], u[0]])
        px, py = xs[m], ys[m]
        along, across = px * u[0] + py * u[1], px * t[0] + py * t[1]
        r = (across.max() - across.min() + 2) / 2  # + 2: a mask pixel is 2 px wide
        out[i] = (along.max() + 1 - r) * u + (across.max() + across.min()) / 2 * t
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(prog="bennunet_train limb-centre", description=__doc__.split("\n\n")[0])
    ap.add_argument("sets", type=Path, nargs="+")
    ap.add_argument("--limit", type=int, default=300)
    a = ap.parse_args(argv)
    bands = [(0, 45), (45, 90), (90, 120), (120, 180)]
    print("| set | frames | limb extremes: median / p95 px | by phase (median px): " + " / ".join(f"{lo}-{hi}" for lo, hi in bands) + " deg | lit centroid: median / p95 px |")
    print("|---|---:|---|---|---|")
    for d in a.sets:
        fs = FrameSet(d, ("test",), a.limit, log=lambda _: None)
        truth = fs.size / 2 + fs.shift
        e = np.linalg.norm(limb_centres(fs) - truth, axis=1)
        s = fs.size
        c = (np.arange(s // 2) + 0.5) * 2
        xs, ys = np.meshgrid(c, c)
        cen = np.array([[xs[m].mean(), ys[m].mean()] if m.any() else [np.nan, np.nan] for m in fs.mask])
        ec = np.linalg.norm(cen - truth, axis=1)
        by = [np.nanmedian(e[(fs.phase >= lo) & (fs.phase < hi)]) if ((fs.phase >= lo) & (fs.phase < hi)).any() else np.nan for lo, hi in bands]
        print(f"| {d.name} | {len(fs)} | {np.nanmedian(e):.2f} / {np.nanpercentile(e, 95):.2f} | " + " / ".join("-" if np.isnan(x) else f"{x:.2f}" for x in by)
              + f" | {np.nanmedian(ec):.2f} / {np.nanpercentile(ec, 95):.2f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
