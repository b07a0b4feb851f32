"""Experiment configs: every committed one loads, and mistakes name the file and key."""

from pathlib import Path

import pytest

from bennunet_train.experiment import ExperimentError, load, set_dir_name

ROOT = Path(__file__).resolve().parents[2]


def test_committed_experiments_load_and_name_their_sets():
    paths = sorted((ROOT / "config/experiments").glob("*.toml"))
    # the seven experiments are all there (later ones may be added beside them)
    assert {f"e{k}" for k in range(1, 8)} <= {p.stem.split("_")[0] for p in paths}, paths
    for p in paths:
        exp = load(p)
        for arm in exp["arms"]:
            assert (ROOT / arm["spec"]).exists(), f"{p}: {arm['spec']}"
            # arms with a sector are regional sets, written as <name>_sNN by `bennunet dataset`
            name = set_dir_name(arm, exp["name"])
            assert name.endswith(f"_s{arm['sector']:02}") if "sector" in arm else name == f"{exp['name']}_{arm['slug']}"
        slugs = [a["slug"] for a in exp["arms"]]
        assert len(slugs) == len(set(slugs)), f"{p}: two arms share a directory"


def test_results_order_experiments_by_number():
    from bennunet_train.results import experiment_order

    names = ["e10_position_recipe", "e2_sector", "e9a_centred_north_up", "e1_shift", "e9b_centred_free_roll", "notes"]
    got = [p.stem for p in sorted((Path(n + ".toml") for n in names), key=experiment_order)]
    assert got == ["e1_shift", "e2_sector", "e9a_centred_north_up", "e9b_centred_free_roll", "e10_position_recipe", "notes"]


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
    arm = '[[arm]]\nlabel = "{}"\nspec = "s"\nnet = "n"\ncount = 1\n'
    p.write_text('name = "x"\ntitle = "t"\nmetric = "m"\n' + arm.format("a") + 'init_arm = "b"\n' + arm.format("b"))
    with pytest.raises(ExperimentError, match=r"bad.toml.*init_arm.*'b'.*earlier arm"):
        load(p)
    # a reworded label keeps its directory through slug, and init_arm finds it by label
    p.write_text('name = "x"\ntitle = "t"\nmetric = "m"\n' + arm.format("a (new words)") + 'slug = "a"\n' + arm.format("b") + 'init_arm = "a (new words)"\n')
    a, b = load(p)["arms"]
    assert (a["slug"], b["slug"], b["init_slug"]) == ("a", "b", "a")
