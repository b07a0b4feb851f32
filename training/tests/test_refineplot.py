"""`plot-refine --labels`: what a converged answer keeps of its start, by direction, against
answers built by hand from a known rule."""

from __future__ import annotations

import csv

import numpy as np

from bennunet_train.refineplot import by_direction

HEAD = "start,file,start_err_pct,err_pct,ncc_start,ncc,detail_ncc,detail_peak,verify_pct,renders,converged,ms,x_m,y_m,z_m,dx_px,dy_px,roll_deg,start_x_m,start_y_m,start_z_m"


def test_an_answer_that_keeps_half_its_start_along_and_none_across_reads_so(tmp_path):
    # 40 frames at 8-12 km in random directions, starts 0.3 % of range off in random
    # directions; each answer keeps half of its start's error along the line of sight,
    # none across it, and adds 0.01 % of range along (alternating sign); one more frame
    # does not converge. Then the slopes are 0.5 and 0, and the medians are by hand.
    rng = np.random.default_rng(3)
    labels, rows = [], []
    want_along, want_across, want_along_m = [], [], []
    for k in range(41):
        d = rng.normal(size=3)
        t = d / np.linalg.norm(d) * rng.uniform(8000, 12000)
        r = np.linalg.norm(t)
        u = t / r
        o = rng.normal(size=3)
        s = t + o / np.linalg.norm(o) * 0.003 * r
        e = s - t
        along = (e @ u) * 0.5 + (1 if k % 2 else -1) * 1e-4 * r
        a = t + along * u
        name = f"images/test_{k:06d}.png"
        labels.append({"file": name, "x_m": t[0], "y_m": t[1], "z_m": t[2]})
        conv = 0 if k == 40 else 1
        rows.append([f"truth+0.3%", name, "0.3000", "0", "0.99", "0.999", "0.8", "0.05", "0", "700", str(conv), "1000", *a, 0, 0, 0, *s])
        if conv:
            want_along.append(abs(along) / r * 100)
            want_along_m.append(along)
            want_across.append(0.0)
    with open(tmp_path / "labels.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["file", "x_m", "y_m", "z_m"])
        w.writeheader()
        w.writerows(labels)
    with open(tmp_path / "refine.csv", "w") as f:
        f.write(HEAD + "\n" + "".join(",".join(str(v) for v in r) + "\n" for r in rows))
    (row,) = by_direction(tmp_path / "refine.csv", tmp_path / "labels.csv")
    assert (row["frames"], row["converged"]) == (41, 40), row
    assert abs(row["slope_along"] - 0.5) < 0.02 and abs(row["slope_across"]) < 1e-9, row
    assert abs(row["along_median_pct"] - np.median(want_along)) < 1e-9 and row["across_median_pct"] < 1e-9, row
    # in metres: the signed mean and rms along, nothing across
    assert abs(row["along_mean_m"] - np.mean(want_along_m)) < 1e-6 and abs(row["along_rms_m"] - np.sqrt(np.mean(np.square(want_along_m)))) < 1e-6, row
    assert row["across_rms_m"] < 1e-6, row
