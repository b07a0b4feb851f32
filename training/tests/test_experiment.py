"""Experiment configs: every committed one loads, and mistakes name the file and key."""

from pathlib import Path

import pytest

from bennunet_train.experiment import ExperimentError, load, set_dir_name

ROOT = Path(__file__).resolve().parents[2]


def test_committed_experiments_load_and_name_their_sets():
    paths = sorted((ROOT / "config/experiments").glob("*.toml"))
    assert len(paths) == 10
    for p in paths:
        exp = load(p)
        for arm in exp["arms"]:
            assert (ROOT / arm["spec"]).exists(), f"{p}: {arm['spec']}"
            # arms with a sector are regional sets, written as <name>_sNN by `bennunet dataset`
            name = set_dir_name(arm, exp["name"])
            assert name.endswith(f"_s{arm['sector']:02}") if "sector" in arm else name == f"{exp['name']}_{arm['slug']}"
        slugs = [a["slug"] for a in exp["arms"]]
        assert len(slugs) == len(set(slugs)), f"{p}: two arms share a directory"


def test_bad_experiments_name_file_and_key(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('name = "x"\ntitle = "t"\nmetric = "m"\n[[arm]]\nlabel = "a"\nspec = "s"\nnet = "n"\ncount = 1\nepochz = 3\n')
    with pytest.raises(ExperimentError, match=r"bad.toml.*epochz"):
        load(p)
    p.write_text('name = "x"\ntitle = "t"\nmetric = "m"\n[[arm]]\nlabel = "a"\nspec = "s"\ncount = 1\n')
    with pytest.raises(ExperimentError, match=r"bad.toml.*'net'"):
        load(p)
    p.write_text('title = "t"\n')
    with pytest.raises(ExperimentError, match=r"bad.toml.*'name'"):
        load(p)
