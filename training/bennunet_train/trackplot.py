"""Plots of the navigation filter on a trajectory set: `bennunet eval`'s filter.csv (error
of the raw fixes and of the filtered state against time, with the filter's 3-sigma
bound; the position's and the state's NEES with their 95 % bands; gated fixes), and the arc itself from the set's
labels.csv in 3-D, with whether the refined answers' errors repeat over the same terrain,
follow the state they started from, or (`--compare` another run's filter.csv) agree with
another run's. `python -m bennunet_train plot-track out/eval/filter.csv
[--labels data/trajectories/mapcam_arc_24h/labels.csv] [--compare out/other/filter.csv] [--out DIR]`."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

NEES3_BAND = (0.2158, 9.348)  # two-sided 95 %, chi-square with 3 dof (src/eval/track.rs)
NEES6_BAND = (1.237, 14.449)  # ... with 6 dof: the state (position and velocity)


def _num(v: str) -> float:
    try:
        return float(v)
    except ValueError:
        return float("nan")


TERRAIN_BINS = ((0.0, 10.0, "near (< 10 deg)"), (10.0, 30.0, "mid (10-30 deg)"), (30.0, 180.0, "far (> 30 deg)"))


def answers_by_terrain(filter_rows, label_rows, min_apart_h=1.5):
    """Do the refined answers' errors repeat where the camera sees the same terrain? Over
    pairs of answers at least `min_apart_h` apart (past the short-lag correlation), the
    mean dot product of their error-per-declared-sigma vectors (body frame) over its value
    at lag 0, binned by the angle between the two sub-spacecraft directions (from the
    labels' true positions, `label_rows` of the filter rows' split in index order).
    Returns {bin name: (correlation, pairs)}; an empty dict without answers."""
    ans = []
    for r in filter_rows:
        if r.get("refine", "0") == "0":
            continue
        s = _num(r["refine_sigma_m"])
        e = np.array([_num(r[k]) for k in ("refined_dx_m", "refined_dy_m", "refined_dz_m")]) / s
        if not (np.isfinite(s) and s > 0 and np.isfinite(e).all()):
            continue
        lab = label_rows[int(r["index"])]
        p = np.array([float(lab[k]) for k in ("x_m", "y_m", "z_m")])
        ans.append((_num(r["time_s"]) / 3600.0, p / np.linalg.norm(p), e))
    if len(ans) < 2:
        return {}
    t = np.array([a[0] for a in ans])
    u = np.array([a[1] for a in ans])
    e = np.array([a[2] for a in ans])
    var = np.mean(np.sum(e * e, axis=1))
    i, j = np.triu_indices(len(ans), k=1)
    keep = np.abs(t[j] - t[i]) >= min_apart_h
    i, j = i[keep], j[keep]
    ang = np.degrees(np.arccos(np.clip(np.sum(u[i] * u[j], axis=1), -1.0, 1.0)))
    dot = np.sum(e[i] * e[j], axis=1)
    out = {}
    for lo, hi, name in TERRAIN_BINS:
        m = (ang >= lo) & (ang < hi)
        out[name] = (float(np.mean(dot[m]) / var) if m.any() else float("nan"), int(m.sum()))
    return out


def _answers(rows):
    """{frame index: (error vector, innovation vector)} of the refined answers the filter
    compared (accepted or gated), both in the body frame, m."""
    out = {}
    for r in rows:
        if r.get("refine") not in ("1", "2"):
            continue
        e = np.array([_num(r[k]) for k in ("refined_dx_m", "refined_dy_m", "refined_dz_m")])
        nu = np.array([_num(r[k]) for k in ("refine_nu_x_m", "refine_nu_y_m", "refine_nu_z_m")])
        if np.isfinite(e).all() and np.isfinite(nu).all():
            out[int(r["index"])] = (e, nu)
    return out


def _slope(y, x):
    return float(np.sum(y * x) / np.sum(x * x)) if np.sum(x * x) > 0 else float("nan")


def answers_against_start(rows, bulk=0.8):
    """Does an answer follow the error of the state it started from? The state's error at
    the answer's frame is the answer's error less its innovation; returns (answers, slope
    of the answer's error on the start's error per axis, their correlation, the same two
    over the `bulk` smallest answers), or None with fewer than 3 answers."""
    a = _answers(rows)
    if len(a) < 3:
        return None
    e = np.array([v[0] for v in a.values()])
    start = e - np.array([v[1] for v in a.values()])
    small = np.linalg.norm(e, axis=1) <= np.quantile(np.linalg.norm(e, axis=1), bulk)
    return (len(a), _slope(e, start), float(np.corrcoef(e.ravel(), start.ravel())[0, 1]),
            _slope(e[small], start[small]), float(np.corrcoef(e[small].ravel(), start[small].ravel())[0, 1]))


def answers_between_runs(rows_a, rows_b, bulk=0.8):
    """Two runs over the same frames (e.g. two [filter] arms): at the frames both refined,
    (frames, median |error| of each run's answers and of their difference (m), correlation
    of their errors per axis, the same over the frames where both are among the `bulk`
    smallest), or None with fewer than 3 such frames."""
    a, b = _answers(rows_a), _answers(rows_b)
    common = sorted(set(a) & set(b))
    if len(common) < 3:
        return None
    ea = np.array([a[k][0] for k in common])
    eb = np.array([b[k][0] for k in common])
    na, nb = np.linalg.norm(ea, axis=1), np.linalg.norm(eb, axis=1)
    small = (na <= np.quantile(na, bulk)) & (nb <= np.quantile(nb, bulk))
    return (len(common), float(np.median(na)), float(np.median(nb)), float(np.median(np.linalg.norm(ea - eb, axis=1))),
            float(np.corrcoef(ea.ravel(), eb.ravel())[0, 1]), float(np.corrcoef(ea[small].ravel(), eb[small].ravel())[0, 1]))


def main(argv=None):
    ap = argparse.ArgumentParser(prog="bennunet-plot-track", description=__doc__.splitlines()[0])
    ap.add_argument("csv", type=Path, help="filter.csv written by bennunet eval on a trajectory set")
    ap.add_argument("--labels", type=Path, help="the set's labels.csv: also plot the arc in 3-D")
    ap.add_argument("--split", default="test")
    ap.add_argument("--compare", type=Path, help="another run's filter.csv over the same frames: how alike the two runs' refined answers are")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    out = a.out or a.csv.parent
    out.mkdir(parents=True, exist_ok=True)
    rows = list(csv.DictReader(open(a.csv, newline="")))
    if not rows:
        raise SystemExit(f"{a.csv}: no rows; run `bennunet eval --data <trajectory set>` with [filter] enabled first")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    other = list(csv.DictReader(open(a.compare, newline=""))) if a.compare else None
    written = []
    for variant in sorted({r["variant"] for r in rows}):
        v = [r for r in rows if r["variant"] == variant]
        st = answers_against_start(v)
        if st:
            print(f"{variant}: {st[0]} refined answers against the state they started from: slope {st[1]:.3f}, correlation {st[2]:.3f} "
                  f"(the 80 % smallest: {st[3]:.3f}, {st[4]:.3f})")
        if other is not None:
            both = answers_between_runs(v, [r for r in other if r["variant"] == variant])
            if both:
                print(f"{variant}: against {a.compare} at {both[0]} frames both refined: median |error| {both[1]:.1f} and {both[2]:.1f} m, "
                      f"of their difference {both[3]:.1f} m; errors correlate {both[4]:.3f} (the 80 % smallest: {both[5]:.3f})")
        t = np.array([_num(r["time_s"]) for r in v]) / 3600.0
        rng = np.array([_num(r["range_m"]) for r in v])
        raw = 100 * np.array([_num(r["raw_err_m"]) for r in v]) / rng
        filt = 100 * np.array([_num(r["filtered_err_m"]) for r in v]) / rng
        bound = 100 * np.array([_num(r["bound_3sigma_m"]) for r in v]) / rng
        nees = np.array([_num(r["nees_pos"]) for r in v])
        nees6 = np.array([_num(r["nees"]) for r in v])
        gate = np.array([int(r["gate"]) for r in v])
        inj = np.array([r["injected"] == "1" for r in v])
        fig, ax = plt.subplots(3, 1, figsize=(11, 10), sharex=True)
        ax[0].plot(t, raw, ".", ms=2, color="0.6", label="raw fixes")
        ax[0].plot(t[gate == 2], raw[gate == 2], "x", ms=4, color="tab:red", label="gated (rejected)")
        if inj.any():
            ax[0].plot(t[inj], raw[inj], "v", ms=5, color="tab:purple", label="injected wrong fix")
        # Render-and-compare refinements seeded by the filter (`bennunet eval --refine`):
        # 1 accepted, 2 beyond the gate, 3 not converged.
        if "refine" in v[0]:
            ref = np.array([int(r["refine"]) for r in v])
            refd = 100 * np.array([_num(r["refined_err_m"]) for r in v]) / rng
            for code, mk, col, name in [(1, "o", "tab:orange", "refined (accepted)"), (2, "s", "tab:red", "refined (gated)"),
                                        (3, "^", "0.3", "refinement not converged")]:
                if (ref == code).any():
                    ax[0].plot(t[ref == code], refd[ref == code], mk, ms=3, mfc="none", color=col, label=name)
        ax[0].plot(t, filt, "-", lw=1.2, color="tab:blue", label="filtered")
        ax[0].plot(t, bound, "--", lw=1, color="tab:green", label="3-sigma bound")
        ax[0].set_yscale("log")
        ax[0].set_ylabel("position error, % of range")
        ax[0].legend(loc="upper right", fontsize=8)
        ax[0].set_title(f"{a.csv.parent.name} ({variant}): raw median {np.nanmedian(raw):.2f} %, filtered {np.nanmedian(filt):.2f} %")
        # Below the band the filter is conservative, above it over-confident; the share
        # inside is over the tracking frames (NaN elsewhere), as in the eval's table.
        for k, (n, band, name) in enumerate([(nees, NEES3_BAND, "position NEES"), (nees6, NEES6_BAND, "state NEES (position, velocity)")]):
            axk = ax[k + 1]
            axk.plot(t, n, ".", ms=2, color="tab:blue")
            axk.axhspan(*band, color="tab:green", alpha=0.15, label=f"95 % band ({3 * (k + 1)} dof)")
            axk.set_yscale("log")
            axk.set_ylabel(name)
            tracked = np.isfinite(n)
            inside = np.mean((n[tracked] >= band[0]) & (n[tracked] <= band[1])) if tracked.any() else 0.0
            below = np.mean(n[tracked] < band[0]) if tracked.any() else 0.0
            axk.legend(loc="upper right", fontsize=8, title=f"{100 * inside:.1f} % of tracking frames inside, {100 * below:.1f} % below")
        ax[2].set_xlabel("time, h")
        fig.tight_layout()
        p = out / f"track_{variant}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    if a.labels:
        lab = [r for r in csv.DictReader(open(a.labels, newline="")) if r["split"] == a.split]
        if not lab:
            raise SystemExit(f"{a.labels}: no rows of split {a.split}")
        if len(lab) < len({r["index"] for r in rows}):
            raise SystemExit(f"{a.labels}: {len(lab)} rows of split {a.split} for {a.csv}'s frames; give the labels of the split that was evaluated (--split)")
        for variant in sorted({r["variant"] for r in rows}):
            bins = answers_by_terrain([r for r in rows if r["variant"] == variant], lab)
            if bins:
                print(f"{variant}: refined answers' error correlation, pairs >= 1.5 h apart, by the angle between their sub-spacecraft points: "
                      + ", ".join(f"{name} {c:+.2f} ({n} pairs)" for name, (c, n) in bins.items()))
        pos = np.array([[float(r["x_m"]), float(r["y_m"]), float(r["z_m"])] for r in lab]) / 1000
        ts = np.array([float(r["time_s"]) for r in lab])
        # The inertial view: the body frame turned back by its rotation (the period from
        # the manifest's spec).
        import json

        m = json.load(open(a.labels.parent / "manifest.json"))
        w = 2 * np.pi / (m["spec"]["trajectory"]["rotation_period_h"] * 3600)
        c, s = np.cos(w * ts), np.sin(w * ts)
        inertial = np.stack([c * pos[:, 0] - s * pos[:, 1], s * pos[:, 0] + c * pos[:, 1], pos[:, 2]], axis=1)
        fig = plt.figure(figsize=(11, 5.5))
        for k, (xyz, name) in enumerate([(pos, "body frame (rotating)"), (inertial, "inertial (body frame at t = 0)")]):
            ax = fig.add_subplot(1, 2, k + 1, projection="3d")
            ax.scatter(xyz[:, 0], xyz[:, 1], xyz[:, 2], c=ts / 3600, s=2, cmap="viridis")
            ax.scatter([0], [0], [0], color="k", s=20)
            ax.set_title(name, fontsize=9)
            ax.set_xlabel("x km")
            ax.set_ylabel("y km")
            ax.set_zlabel("z km")
        fig.suptitle(f"{a.labels.parent.name} ({a.split}): {len(lab)} frames over {ts[-1] / 3600:.1f} h, colour = time")
        p = out / "trajectory_3d.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        written.append(p)
    for p in written:
        print(f"wrote {p}")


if __name__ == "__main__":
    main()
