"""The de-scaled crop the trunk sees, plain and blurred, for the same views in two sets
(e.g. one rendered from the shape model trained on and one from a model not trained on,
same seed): a grid a person can compare at a glance (docs/img/blurred_crop.png).

    training/py -m bennunet_train plot-crops SET_A SET_B --sigma 0.8 --frames 4 --out docs/img/blurred_crop.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(prog="bennunet_train plot-crops", description=__doc__.split("\n\n")[0])
    ap.add_argument("sets", type=Path, nargs=2)
    ap.add_argument("--sigma", type=float, default=0.8, help="the crop blur (px of the 112 px crop)")
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .levers import Arm, FrameSet, blur

    arm = Arm({"label": "crops", "input": "descale", "sun": True, "heads": "sector"}, {})
    sets = [FrameSet(d, ("test",), a.frames, log=lambda _: None) for d in a.sets]
    n = min(len(s) for s in sets)
    fig, ax = plt.subplots(n, 4, figsize=(8, 2.1 * n), squeeze=False)
    for i in range(n):
        for c, fs in enumerate(sets):
            # the label's centre, no jitter: the crop as the rule makes it
            x, _, _ = arm.prepare(fs, np.array([i]), 1.0, None, noise=False)
            for b, img in enumerate((x, blur(x, a.sigma))):
                p = ax[i, 2 * c + b]
                p.imshow(img[0, 0].cpu().numpy(), cmap="gray", vmin=0, vmax=1)
                p.set_xticks([]); p.set_yticks([])
                if i == 0:
                    p.set_title(f"{a.sets[c].name}, {'plain' if b == 0 else f'blurred {a.sigma:g} px'}", fontsize=9)
        ax[i, 0].set_ylabel(f"{sets[0].range[i] / 1000:.1f} km, phase {sets[0].phase[i]:.0f}", fontsize=8)
    fig.suptitle("The de-scaled crop (112 px) the trunk sees, plain and blurred", fontsize=10)
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=80)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main(sys.argv[1:])
