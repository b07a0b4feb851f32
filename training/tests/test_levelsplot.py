"""`plot-levels`: the assumption level read from each run's `onboard` record, and each
set's figures, from summary.json files written by hand."""

from __future__ import annotations

import json

from bennunet_train.levelsplot import main, read, table


def summary(top1, med, p95, onboard=None):
    s = {
        "data/heldout/a": [["int8", {"sector_top1": top1, "position_pct": [med, p95]}]],
        "data/heldout/a int8 breakdown": [],
        "real": [],
    }
    if onboard is not None:
        s["onboard"] = onboard
    return s


def test_levels_are_named_by_their_onboard_record_and_tabled_per_set(tmp_path, capsys):
    runs = []
    for name, s in [
        ("none", summary(0.5, 8.0, 100.0, {"roll_prior_sigma_deg": 1.0, "sun": True, "attitude_sigma_deg": None, "attitude_use": "none"})),
        ("full", summary(0.99, 2.0, 8.0, {"roll_prior_sigma_deg": 1.0, "sun": True, "attitude_sigma_deg": 0.002, "attitude_use": "full"})),
        ("old", summary(0.7, 5.0, 50.0)),
    ]:
        d = tmp_path / name
        d.mkdir()
        (d / "summary.json").write_text(json.dumps(s))
        runs.append(d)
    levels = read(runs)
    assert [n for n, _ in levels] == ["roll 1 deg + Sun", "roll 1 deg + Sun + attitude 0.002 deg", "old"]
    assert levels[1][1] == {"data/heldout/a": (0.99, 2.0, 8.0)}
    t = table(levels).splitlines()
    assert t[0] == "| level | a |" and t[3] == "| roll 1 deg + Sun + attitude 0.002 deg | 0.990 / 2.00 / 8.0 |"
    main([str(r) for r in runs] + ["--out", str(tmp_path / "levels.png")])
    assert (tmp_path / "levels.png").stat().st_size > 1000
    assert "0.500 / 8.00 / 100.0" in capsys.readouterr().out
