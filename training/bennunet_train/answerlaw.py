"""The refined answers' errors against the sigma law that declared them
(`[refine] fix_sigma_*` of config/bennunet.toml, `RefineConfig::fix_sigma_at`), from the
filter_inputs.csv that `bennunet eval --refine` writes on a trajectory set: per run, the
answers' error along the line of sight and across it over their declared sigma there (1:
honest), by range; and the law's own-part keys fitted by maximum likelihood to the answers
without a model part (`answer_model_m2` 0: frames of the candidates' own shape model).
`python -m bennunet_train answer-law out/run/filter_inputs.csv [more ...] [--fit] [--out DIR] [--oracle-out DIR]`
(`--oracle-out`: the same inputs with the answers' covariance calibrated by the truth, a bound
for `bennunet refilter`; `--held-out DIR --held KA KX DEG`: the same inputs with the answers
declared as held ones, `[refine] held_along_scale`, `held_across_scale`, `attitude_sigma_deg`
of config/navd.toml, as the lane would: a sweep of those keys by `bennunet refilter`)."""

from __future__ import annotations

import argparse
import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

RANGE_BINS_KM = ((0.0, 9.0), (9.0, 12.0), (12.0, 1e9))


@dataclass
class Answers:
    """One run's converged answers that entered the filter: range (m, the truth's), the
    whole-image mismatch 1 - ncc, the error along the line of sight (signed, m) and across
    it (rms per axis, m), the declared sigma along and across (m, from the covariance), and
    the model-mismatch variance within it (m^2)."""

    range_m: np.ndarray
    mismatch: np.ndarray
    err_along: np.ndarray
    err_across: np.ndarray
    sigma_along: np.ndarray
    sigma_across: np.ndarray
    model_m2: np.ndarray


def _f(r, k):
    return float(r[k])


_COV = ("xx", "xy", "xz", "yy", "yz", "zz")
_COV_AT = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _cov(r) -> np.ndarray:
    """An answer's covariance (B, m^2) from its row's upper triangle."""
    c = [_f(r, f"answer_c{q}_m2") for q in _COV]
    return np.array([[c[0], c[1], c[2]], [c[1], c[3], c[4]], [c[2], c[4], c[5]]])


def _set_cov(r, m: np.ndarray) -> None:
    """The row's answer covariance set to `m` (its upper triangle, written exactly)."""
    for q, (i, j) in zip(_COV, _COV_AT):
        r[f"answer_c{q}_m2"] = repr(float(m[i, j]))


def answers(rows) -> Answers:
    """The answers of one variant's rows of filter_inputs.csv, each at its own frame's
    truth (`answer_at_ns`); the line of sight is the answer's own direction, as the law's."""
    by_t = {r["t_ns"]: r for r in rows}
    out = []
    for r in rows:
        if r.get("answer") != "1":
            continue
        t = by_t.get(r["answer_at_ns"])
        if t is None:
            continue
        truth = np.array([_f(t, k) for k in ("true_x_m", "true_y_m", "true_z_m")])
        z = np.array([_f(r, k) for k in ("answer_x_m", "answer_y_m", "answer_z_m")])
        cov = _cov(r)
        u = z / np.linalg.norm(z)
        e = z - truth
        along = float(e @ u)
        s_along2 = float(u @ cov @ u)
        across2 = max(float(e @ e) - along * along, 0.0) / 2.0
        out.append((np.linalg.norm(truth), 1.0 - _f(r, "refine_ncc"), along, np.sqrt(across2), np.sqrt(s_along2),
                    np.sqrt(max(np.trace(cov) - s_along2, 0.0) / 2.0), _f(r, "answer_model_m2")))
    a = np.array(out, dtype=float).reshape(-1, 7)
    return Answers(*a.T)


def ratios(a: Answers, mask=None):
    """(answers, rms error / declared sigma along, across per axis) over `mask`."""
    m = np.ones(len(a.range_m), bool) if mask is None else mask
    if not m.any():
        return 0, float("nan"), float("nan")
    return (int(m.sum()), float(np.sqrt(np.mean((a.err_along[m] / a.sigma_along[m]) ** 2))),
            float(np.sqrt(np.mean((a.err_across[m] / a.sigma_across[m]) ** 2))))


def oracle_rows(rows, bins_km=RANGE_BINS_KM):
    """A bound, not a method: `rows` of one variant of filter_inputs.csv with each
    answer's covariance rescaled along its line of sight and across it by the run's own
    rms error / declared sigma there in its range band (from the truth), and its
    model-mismatch variance with it; what `bennunet refilter` makes of such answers is
    the best any sigma law calibrated per arc, direction and range could give that
    filter. Returns (new rows, {band: (along scale, across scale)})."""
    ans = answers(rows)
    edges = [lo * 1e3 for lo, _ in bins_km[1:]]
    band = np.searchsorted(edges, ans.range_m, side="right")
    scales = {}
    for b in sorted(set(band.tolist())):
        _, along, across = ratios(ans, band == b)
        scales[b] = (along, across)
    out, k = [], 0
    by_t = {r["t_ns"]: r for r in rows}
    for r in rows:
        r = dict(r)
        if r.get("answer") == "1" and r["answer_at_ns"] in by_t:
            ka, kc = scales[int(band[k])]
            k += 1
            z = np.array([_f(r, q) for q in ("answer_x_m", "answer_y_m", "answer_z_m")])
            u = z / np.linalg.norm(z)
            cov = _cov(r)
            uu = np.outer(u, u)
            d = ka * uu + kc * (np.eye(3) - uu)
            new = d @ cov @ d
            _set_cov(r, new)
            r["answer_model_m2"] = repr(float(_f(r, "answer_model_m2") * np.trace(new) / np.trace(cov)))
        out.append(r)
    return out, scales


def apparent_radius_px(range_m, body_radius_m=245.0, fov_deg=3.97, size_px=224):
    """The body's apparent radius in px of the refined frame, as `LaneConfig::covariance`."""
    return np.arctan(body_radius_m / range_m) / (np.radians(fov_deg) / size_px)


def fit_law(r_px, mismatch, err_along_px, err_across_px, radius_ref_px=70.0, residual=0.002,
            exponents=np.arange(0.0, 4.0001, 0.05), mismatch_exponents=np.arange(0.0, 3.0001, 0.05)):
    """The own part of the law, sigma_across = p0 (ref / r)^a (mismatch / residual)^c px
    and sigma_along = ratio x that, fitted by maximum likelihood (Gaussian errors: each
    answer one error along, two across, per-axis px of r): a grid over (a, c), p0 and the
    ratio in closed form. Returns (p0, a, c, ratio)."""
    x = np.log(radius_ref_px / r_px)
    y = np.log(np.maximum(mismatch, 1e-9) / residual)
    ea2, et2 = err_along_px ** 2, err_across_px ** 2
    best = None
    for a in exponents:
        for c in mismatch_exponents:
            sh2 = np.exp(2 * (a * x + c * y))
            p_t2 = np.mean(et2 / sh2)
            p_a2 = np.mean(ea2 / sh2)
            # -2 log-likelihood up to a constant: 2 across axes and 1 along each answer
            nll = np.sum(2 * np.log(p_t2 * sh2) + 2 * et2 / (p_t2 * sh2) + np.log(p_a2 * sh2) + ea2 / (p_a2 * sh2))
            if best is None or nll < best[0]:
                best = (nll, np.sqrt(p_t2), a, c, np.sqrt(p_a2 / p_t2))
    return tuple(float(v) for v in best[1:])


def held_rows(rows, along_scale, across_scale, attitude_deg):
    """`rows` of one variant of filter_inputs.csv with each answer's covariance declared as
    the refinement lane declares an answer refined with the camera attitude held
    (`LaneConfig::covariance`): the law's sigma (read along the answer's line of sight: the
    law is isotropic, so the inputs must come from a run whose held answers had
    `held_along_scale` 1, or whose answers were not held) times `along_scale` along it, and
    times `across_scale` across it plus the range times `attitude_deg`. Answers with a
    model part are refused (its split is the lane's, not rebuilt here)."""
    out = []
    for r in rows:
        r = dict(r)
        if r.get("answer") == "1":
            if r.get("answer_model_m2") and _f(r, "answer_model_m2") != 0.0:
                raise SystemExit(f"answer at t_ns {r['t_ns']} has a model part: --held rebuilds only answers without one")
            z = np.array([_f(r, q) for q in ("answer_x_m", "answer_y_m", "answer_z_m")])
            rng = np.linalg.norm(z)
            u = z / rng
            law2 = float(u @ _cov(r) @ u)
            along2 = along_scale**2 * law2
            across2 = across_scale**2 * law2 + (rng * np.radians(attitude_deg)) ** 2
            uu = np.outer(u, u)
            _set_cov(r, across2 * (np.eye(3) - uu) + along2 * uu)
        out.append(r)
    return out


def _write(dst, rows, fieldnames):
    with open(dst, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fieldnames, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="bennunet-answer-law", description=__doc__.splitlines()[0])
    ap.add_argument("inputs", type=Path, nargs="+", help="filter_inputs.csv of `bennunet eval --refine` on a trajectory set")
    ap.add_argument("--fit", action="store_true", help="fit the law's own part to the answers without a model part of every file given")
    ap.add_argument("--fov-deg", type=float, default=3.97, help="the frames' field of view (MapCam)")
    ap.add_argument("--size", type=int, default=224, help="the refined frame's side, px")
    ap.add_argument("--body-radius-m", type=float, default=245.0)
    ap.add_argument("--out", type=Path, help="write answer_law.png here")
    ap.add_argument("--oracle-out", type=Path,
                    help="write each input again here (oracle_<run>.csv) with its answers' covariance calibrated by the truth per "
                         "direction and range band: a bound for `bennunet refilter`, not a method")
    ap.add_argument("--held-out", type=Path, help="write each input again here (held_<run>.csv) with its answers declared as held ones (--held)")
    ap.add_argument("--held", type=float, nargs=3, metavar=("ALONG", "ACROSS", "DEG"), default=(1.0, 0.02, 0.002),
                    help="[refine] held_along_scale, held_across_scale, attitude_sigma_deg for --held-out")
    a = ap.parse_args(argv)
    pooled = []
    print("run: answers, rms error / declared sigma along the line of sight / across it (per axis); the same by range")
    for f in a.inputs:
        rows = list(csv.DictReader(open(f, newline="")))
        if not rows:
            raise SystemExit(f"{f}: no rows; run `bennunet eval --data <trajectory set> --refine` first")
        v = rows[0]["variant"]
        ans = answers([r for r in rows if r["variant"] == v])
        if len(ans.range_m) == 0:
            print(f"{f}: no converged answers entered the filter")
            continue
        n, al, ac = ratios(ans)
        by = "  ".join(f"{lo:.0f}-{hi:.0f} km: {rr[1]:.2f} / {rr[2]:.2f}" if hi < 1e8 else f">{lo:.0f} km: {rr[1]:.2f} / {rr[2]:.2f}"
                       for lo, hi in RANGE_BINS_KM for rr in [ratios(ans, (ans.range_m >= lo * 1e3) & (ans.range_m < hi * 1e3))])
        model = np.median(ans.model_m2 / (ans.sigma_across ** 2))
        print(f"{f} ({v}): {n} answers, {al:.2f} / {ac:.2f}; {by}; model share median {model:.2f}")
        pooled.append(ans)
        if a.oracle_out:
            a.oracle_out.mkdir(parents=True, exist_ok=True)
            new, scales = oracle_rows([r for r in rows if r["variant"] == v])
            dst = a.oracle_out / f"oracle_{f.parent.name}.csv"
            _write(dst, new, list(rows[0].keys()))
            print(f"  wrote {dst}: scales along / across by band " + ", ".join(f"{b}: {x:.2f} / {y:.2f}" for b, (x, y) in scales.items()))
        if a.held_out:
            a.held_out.mkdir(parents=True, exist_ok=True)
            dst = a.held_out / f"held_{f.parent.name}.csv"
            _write(dst, held_rows([r for r in rows if r["variant"] == v], *a.held), list(rows[0].keys()))
            print(f"  wrote {dst}: answers declared as held ones, along / across / deg {a.held[0]} / {a.held[1]} / {a.held[2]}")
    if not pooled:
        raise SystemExit("no answers in any file")
    if a.fit:
        p = Answers(*[np.concatenate([getattr(x, k) for x in pooled]) for k in Answers.__dataclass_fields__])
        own = p.model_m2 == 0.0
        if own.sum() < 20:
            raise SystemExit(f"{own.sum()} answers without a model part: too few to fit (give runs on the candidates' own shape model)")
        r = apparent_radius_px(p.range_m[own], a.body_radius_m, a.fov_deg, a.size)
        to_px = r / p.range_m[own]
        p0, ex, cx, ratio = fit_law(r, p.mismatch[own], p.err_along[own] * to_px, p.err_across[own] * to_px)
        print(f"fit over {own.sum()} answers without a model part: fix_sigma_px = {p0:.3f}, fix_sigma_exponent = {ex:.2f}, "
              f"fix_sigma_residual_exponent = {cx:.2f}, fix_sigma_along_ratio = {ratio:.3f}")
        if a.out:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt

            a.out.mkdir(parents=True, exist_ok=True)
            mis = np.maximum(p.mismatch[own], 1e-9) / 0.002
            norm = (mis ** cx)
            fig, ax = plt.subplots(1, 1, figsize=(8, 5))
            ax.loglog(r, p.err_across[own] * to_px / norm, ".", ms=3, color="tab:blue", label="across (per axis)")
            ax.loglog(r, np.abs(p.err_along[own]) * to_px / norm, ".", ms=3, color="tab:orange", label="along")
            rr = np.linspace(r.min(), r.max(), 50)
            ax.loglog(rr, p0 * (70.0 / rr) ** ex, "-", color="tab:blue", label=f"fitted sigma across: {p0:.3f} (70/r)^{ex:.2f}")
            ax.loglog(rr, ratio * p0 * (70.0 / rr) ** ex, "-", color="tab:orange", label=f"... along: x {ratio:.2f}")
            ax.set_xlabel("apparent radius r, px of the refined frame")
            ax.set_ylabel(f"error, px of r, / (mismatch / 0.002)^{cx:.2f}")
            ax.legend(fontsize=8)
            ax.set_title(f"refined answers' errors and the fitted law ({own.sum()} answers)")
            fig.tight_layout()
            fig.savefig(a.out / "answer_law.png", dpi=110)
            print(f"wrote {a.out / 'answer_law.png'}")


if __name__ == "__main__":
    main()
