"""The navigation filter end to end on a tiny trajectory set of the embedded asteroid:
`bennunet dataset` (trajectory kind), `bennunet eval` with injected faults (the filter on
the committed bundle's fixes), and `plot-track`."""

from __future__ import annotations

import csv
import os
import subprocess
from pathlib import Path

import pytest

from bennunet_train.trackplot import main as plot_track

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(os.environ.get("BENNUNET_BIN", ROOT / "target" / "release" / "bennunet"))


def _tiny_arc(tmp_path, frames):
    """The 24 h arc's spec on the embedded asteroid at 64 px: its test arc's labels.csv."""
    if not BIN.exists():
        pytest.fail(f"{BIN} not found: run `cargo build --release` first (or set BENNUNET_BIN)")
    spec = ROOT / "config" / "trajectories" / "mapcam_arc_24h.toml"
    subprocess.run([str(BIN), "dataset", str(spec), "--count", "1", "--test-count", str(frames), "--shape", "procedural", "--size", "64",
                    "--out", str(tmp_path / "data")], check=True, cwd=ROOT, capture_output=True)
    return tmp_path / "data" / "mapcam_arc_24h" / "labels.csv"


def test_answers_that_err_by_the_terrain_in_view_correlate_over_it_and_white_ones_do_not():
    # 200 answers over 20 h, the sub-spacecraft point going round the equator every 4 h:
    # errors that are a fixed function of the longitude in view correlate ~1 between
    # answers over the same terrain, hours apart, and below 0 across the body (cos of the
    # angle); white errors correlate ~0 in every bin.
    import numpy as np
    from bennunet_train.trackplot import answers_by_terrain

    rng = np.random.default_rng(7)
    n = 200
    t = np.arange(n) * 360.0
    lon = 2 * np.pi * t / (4 * 3600.0)
    labels = [{"x_m": 8000 * np.cos(a), "y_m": 8000 * np.sin(a), "z_m": 0.0} for a in lon]

    def rows(err):
        return [{"index": str(k), "time_s": str(t[k]), "refine": "1", "refine_sigma_m": "10",
                 "refined_dx_m": str(10 * err[k][0]), "refined_dy_m": str(10 * err[k][1]), "refined_dz_m": str(10 * err[k][2])}
                for k in range(n)]

    terrain = answers_by_terrain(rows([(np.cos(a), np.sin(a), 0.0) for a in lon]), labels)
    white = answers_by_terrain(rows(rng.normal(size=(n, 3))), labels)
    assert terrain["near (< 10 deg)"][0] > 0.95 and terrain["far (> 30 deg)"][0] < 0.5, terrain
    assert all(abs(c) < 0.1 and k > 100 for c, k in white.values()), white
    assert answers_by_terrain([], labels) == {}


def test_answers_that_follow_their_start_and_two_runs_that_agree_are_told_apart():
    # Answers whose error is half their start's plus their own white part: the slope
    # comes back 0.5; a second run with the same answers agrees to the metre (correlation
    # 1), one with fresh white answers correlates ~0.
    import numpy as np
    from bennunet_train.trackplot import answers_against_start, answers_between_runs

    rng = np.random.default_rng(3)
    n = 400

    def rows(start, own):
        err = 0.5 * start + own
        nu = err - start
        return [{"index": str(k), "refine": "1", **{f"refined_d{c}_m": str(err[k][i]) for i, c in enumerate("xyz")},
                 **{f"refine_nu_{c}_m": str(nu[k][i]) for i, c in enumerate("xyz")}} for k in range(n)]

    start = rng.normal(size=(n, 3)) * 10
    a = rows(start, rng.normal(size=(n, 3)) * 5)
    st = answers_against_start(a)
    assert st[0] == n and abs(st[1] - 0.5) < 0.05, st
    same = answers_between_runs(a, a)
    assert same[3] == 0.0 and same[4] > 0.999, same
    fresh = answers_between_runs(rows(np.zeros((n, 3)), rng.normal(size=(n, 3))), rows(np.zeros((n, 3)), rng.normal(size=(n, 3))))
    assert abs(fresh[4]) < 0.1 and fresh[3] > fresh[1], fresh
    assert answers_against_start([]) is None and answers_between_runs(a[:2], a[:2]) is None


def test_a_trajectory_runs_through_the_filter_with_faults_and_plots(tmp_path):
    labels = _tiny_arc(tmp_path, 40)
    test = [r for r in csv.DictReader(open(labels)) if r["split"] == "test"]
    assert [float(r["time_s"]) for r in test] == [60.0 * k for k in range(40)]
    out = tmp_path / "eval"
    r = subprocess.run([str(BIN), "eval", "--data", str(labels.parent), "--precision", "int8", "--inject-wrong", "20,3",
                        "--inject-restart", "30", "--out", str(out)], check=True, cwd=ROOT, capture_output=True, text=True)
    assert "navigation filter" in r.stdout, r.stdout
    rows = list(csv.DictReader(open(out / "filter.csv")))
    assert [int(x["index"]) for x in rows] == list(range(40))
    # Only the three frames asked for carry an injected fix (where the estimator posed).
    assert {int(x["index"]) for x in rows if x["injected"] == "1"} <= {20, 21, 22}
    # The restart drops the state: frame 30 is not tracking (its fix, if any, is collected).
    assert rows[30]["filter_status"] == "1" and rows[30]["gate"] in ("0", "3"), rows[30]
    # Faults need a timed set: an untimed one is refused with the reason.
    bad = subprocess.run([str(BIN), "eval", "--data", str(ROOT / "cross" / "frames"), "--precision", "int8", "--inject-restart", "3",
                          "--out", str(tmp_path / "bad")], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode != 0 and "trajectory set" in bad.stderr, bad.stderr
    _refilter_reproduces(out, tmp_path / "refilter", [])
    plot_track([str(out / "filter.csv"), "--labels", str(labels), "--out", str(tmp_path / "plots")])
    assert (tmp_path / "plots" / "track_int8.png").stat().st_size > 10_000
    assert (tmp_path / "plots" / "trajectory_3d.png").stat().st_size > 10_000


def _refilter_reproduces(run, out, args):
    """`bennunet refilter` of a run's filter_inputs.csv under the run's own [filter] writes
    the run's filter.csv to the byte; another [filter] (--set) writes another; a key the
    filter does not have is refused by name."""
    subprocess.run([str(BIN), "refilter", str(run / "filter_inputs.csv"), *args, "--out", str(out)], check=True, cwd=ROOT,
                   capture_output=True, text=True)
    assert (out / "filter.csv").read_text() == (run / "filter.csv").read_text()
    r = subprocess.run([str(BIN), "refilter", str(run / "filter_inputs.csv"), *args, "--set", "filter.fix_sigma_scale=3",
                        "--out", str(out / "x3")], check=True, cwd=ROOT, capture_output=True, text=True)
    assert "filter.fix_sigma_scale=3" in r.stdout, r.stdout
    assert (out / "x3" / "filter.csv").read_text() != (run / "filter.csv").read_text()
    bad = subprocess.run([str(BIN), "refilter", str(run / "filter_inputs.csv"), *args, "--set", "filter.no_such_key=1",
                          "--out", str(out / "bad")], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode != 0 and "no_such_key" in bad.stderr, bad.stderr


def test_refinements_seeded_by_the_filter_run_at_their_period_and_never_pass_a_bad_answer(tmp_path):
    # Bundle 7 (models/) knows Bennu, not the embedded asteroid: its fixes (and so the
    # filter's state) are far off here, and a refinement from them must end "not
    # converged" or gated, never as an accepted answer more than 5 % of range off. (The
    # trunk bundle's fixes on these 64 px frames, 80 % off, never let the filter's sigma
    # fall to where a refinement starts: nothing to test.)
    arc = _tiny_arc(tmp_path, 30).parent
    out = tmp_path / "eval"
    # The embedded asteroid (262 m) is larger than Bennu: at the arc's 6.4 km start the
    # frame cuts its disc, which the estimator declares (`silhouette_cut`, no fix for the
    # filter). This test is about the refinements, so the check is off in its navd config.
    navd = (ROOT / "config" / "navd.toml").read_text()
    assert "max_cut_border_fraction = " in navd
    navd_copy = tmp_path / "navd.toml"
    navd_copy.write_text("\n".join("max_cut_border_fraction = 1.0" if l.startswith("max_cut_border_fraction = ") else l
                                    for l in navd.splitlines()) + "\n")
    r = subprocess.run([str(BIN), "eval", "--models", "models", "--data", str(arc), "--precision", "int8", "--refine",
                        "--refine-shape", "procedural", "--refine-period-s", "600", "--navd-config", str(navd_copy),
                        "--out", str(out)],
                       check=True, cwd=ROOT, capture_output=True, text=True)
    assert "refinements: run / converged / accepted" in r.stdout, r.stdout
    rows = list(csv.DictReader(open(out / "filter.csv")))
    ran = [x for x in rows if x["refine"] != "0"]
    assert ran, "no refinement ran: the filter never tracked precisely enough ([refine] max_start_sigma_fraction)"
    times = [float(x["time_s"]) for x in ran]
    assert all(b - a >= 600.0 for a, b in zip(times, times[1:])), times
    for x in ran:
        assert x["filter_status"] == "2", x
        err_pct = 100 * float(x["refined_err_m"]) / float(x["range_m"])
        assert x["refine"] != "1" or err_pct <= 5.0, x
    # the filter alone again over the run's fixes and answers: the run to the byte
    _refilter_reproduces(out, tmp_path / "refilter", ["--models", "models", "--navd-config", str(navd_copy)])
    # --refine needs the filter: refused with the reason.
    bad = subprocess.run([str(BIN), "eval", "--data", str(arc), "--precision", "int8", "--refine",
                          "--no-filter", "--out", str(tmp_path / "bad")], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode != 0 and "navigation filter" in bad.stderr, bad.stderr
