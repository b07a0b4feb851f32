"""End to end on a tiny data set of the embedded asteroid: every net kind trains (loss
goes down), exports, quantizes, and runs in tract from the Rust side."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch

from bennunet_train.config import NetConfig
from bennunet_train.export import graphs, load_trained
from bennunet_train.suite import main_suite
from bennunet_train.train import train

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(os.environ.get("BENNUNET_BIN", ROOT / "target" / "release" / "bennunet"))
CFG = ROOT / "config" / "training"
ROLES = {"shift", "sector", "sector_td_cnn", "sector_td_gru", "position", "roll"}


def make_data(out: Path) -> Path:
    if not BIN.exists():
        pytest.fail(f"{BIN} not found: run `cargo build --release` first (or set BENNUNET_BIN)")
    specs = [str(ROOT / "config" / "datasets" / f) for f in ("sr_rr_br_o10_se_ng.toml", "sr_rr_br.toml", "sequence.toml", "regional.toml")]
    subprocess.run([str(BIN), "dataset", *specs, "--sectors", "0", "--count", "160", "--test-count", "8", "--shape", "procedural",
                    "--size", "64", "--out", str(out)], check=True, cwd=ROOT, capture_output=True)
    return out


@pytest.fixture(scope="session")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny")
    data = make_data(d / "data")
    suite = d / "suite.toml"
    suite.write_text("\n".join(
        f'[[net]]\nconfig = "{CFG / c}"\n' + ("sectors = [0]\n" if c in ("position.toml", "roll.toml") else "")
        for c in ("shift.toml", "sector.toml", "sector_td.toml", "position.toml", "roll.toml")))
    main_suite([str(suite), "--data", str(data), "--runs", str(d / "runs"), "--bundle", str(d / "bundle"), "--epochs", "3", "--input-size", "32"])
    return d


def nn_check(model: Path, shapes, io: Path | None = None) -> dict:
    args = [str(BIN), "nn-check", str(model), "--shape", ";".join(",".join(map(str, s)) for s in shapes), "--runs", "2"]
    if io:
        args += ["--io", str(io)]
    r = subprocess.run(args, check=True, capture_output=True, text=True)
    return json.loads(r.stdout)


def test_every_net_kind_trains_and_its_loss_goes_down(tiny):
    runs = sorted((tiny / "runs").iterdir())
    assert {r.name for r in runs} == {"shift", "sector", "sector_td", "position_s00", "roll_s00"}
    for r in runs:
        rows = (r / "curves.csv").read_text().splitlines()
        assert len(rows) == 4, r
        first, last = (float(x.split(",")[2]) for x in (rows[1], rows[-1]))
        assert last < first, f"{r.name}: train loss {first} -> {last}"
        assert (r / "curves.png").stat().st_size > 1000


def test_manifest_lists_every_role_with_checksums(tiny):
    b = tiny / "bundle"
    m = tomllib.loads((b / "manifest.toml").read_text())
    assert m["format"] == 1
    assert {n["role"] for n in m["net"]} == ROLES
    for n in m["net"]:
        assert hashlib.sha256((b / n["file"]).read_bytes()).hexdigest() == n["sha256"]
        assert hashlib.sha256((b / n["float_file"]).read_bytes()).hexdigest() == n["float_sha256"]
        assert n["input_size"] == 32 and n["source_size"] == 64
        # The roll window of the frames each net saw: every committed spec turns a full
        # circle (the estimator treats a narrower window as a north-up bundle).
        spec = json.loads((tiny / "data" / n["dataset"] / "manifest.json").read_text())["spec"]
        assert n["roll_deg"] == spec["augment"]["roll_deg"] == [0.0, 360.0], n["name"]
    pos = next(n for n in m["net"] if n["role"] == "position")
    assert pos["sector"] == 0 and len(pos["output_offset"]) == 3 and pos["output_scale"][0] > 100


def test_float_onnx_in_tract_matches_pytorch(tiny):
    rng = np.random.default_rng(1)
    for run in sorted((tiny / "runs").iterdir()):
        summary = json.loads((run / "summary.json").read_text())
        model = load_trained(run, summary)
        for suffix, mod, ex, _, _ in graphs(model, summary):
            name = summary["name"] + (f"_{suffix}" if suffix else "")
            xs = [torch.from_numpy(rng.random(e.shape, dtype=np.float32)) for e in ex]
            with torch.no_grad():
                want = mod(*xs)
            want = want if isinstance(want, tuple) else (want,)
            io = tiny / f"{name}.io.json"
            io.write_text(json.dumps({"inputs": [x.flatten().tolist() for x in xs], "outputs": [w.flatten().tolist() for w in want]}))
            r = nn_check(tiny / "bundle" / "float" / f"{name}.onnx", [list(e.shape) for e in ex], io)
            assert r["max_abs_diff"] < 1e-4, f"{name}: tract vs PyTorch {r['max_abs_diff']}"


def test_int8_models_use_integer_kernels_and_keep_accuracy(tiny):
    m = tomllib.loads((tiny / "bundle" / "manifest.toml").read_text())
    for n in m["net"]:
        if n["quantization"] != "int8-qoperator":
            continue
        r = nn_check(tiny / "bundle" / n["file"], [[1, 1, 32, 32]])
        assert r["integer_kernels"] > 0, f"{n['file']}: no integer kernels: {r['kernels']}"
        assert r["float_kernels"] == 0, f"{n['file']}: float conv/matmul left: {r['kernels']}"
        for k, v in n["metrics"].items():
            if k.startswith("float_"):
                q = n["metrics"]["int8_" + k[6:]]
                assert abs(q - v) <= 0.05 * abs(v) + 1e-6, f"{n['name']} {k[6:]}: float {v}, int8 {q}"


@pytest.mark.parametrize("optimizer,lr", [("sgd", None), ("adamw", 2e-3)])
def test_training_resumes_to_the_same_weights(tmp_path, optimizer, lr):
    data = make_data(tmp_path / "data") if not (tmp_path / "data").exists() else tmp_path / "data"
    cfg = NetConfig.load(CFG / "sector.toml", epochs=3, input_size=32, optimizer=optimizer, lr=lr)

    class Stop(Exception):
        pass

    def interrupt_after_two(msg):
        if "epoch 2/3" in msg:
            raise Stop

    with pytest.raises(Stop):
        train(cfg, data, tmp_path / "a", log=interrupt_after_two)
    logs = []
    train(cfg, data, tmp_path / "a", log=logs.append)
    assert any("resuming after epoch 2" in l for l in logs), logs
    train(cfg, data, tmp_path / "b", log=lambda m: None)
    a = torch.load(tmp_path / "a" / "sector" / "checkpoint.pt", weights_only=False)["model"]
    b = torch.load(tmp_path / "b" / "sector" / "checkpoint.pt", weights_only=False)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a), "resumed training differs from uninterrupted training"


def test_fine_tuning_starts_from_the_named_runs_weights(tmp_path):
    data = make_data(tmp_path / "data")
    src = NetConfig.load(CFG / "sector.toml", epochs=2, input_size=32)
    train(src, data, tmp_path / "src", log=lambda m: None)
    a = torch.load(tmp_path / "src" / "sector" / "best.pt", weights_only=False)["model"]
    # a learning rate too small to move the weights: what comes out is what went in
    still = dict(epochs=1, input_size=32, lr=1e-12, seed=7)
    tuned = NetConfig.load(CFG / "sector.toml", init_from=str(tmp_path / "src"), **still)
    train(tuned, data, tmp_path / "tuned", log=lambda m: None)
    fresh = NetConfig.load(CFG / "sector.toml", **still)
    train(fresh, data, tmp_path / "fresh", log=lambda m: None)
    t = torch.load(tmp_path / "tuned" / "sector" / "checkpoint.pt", weights_only=False)["model"]
    f = torch.load(tmp_path / "fresh" / "sector" / "checkpoint.pt", weights_only=False)["model"]
    weights = [k for k in a if k.endswith("weight")]
    assert weights
    assert all(torch.allclose(t[k], a[k], atol=1e-6) for k in weights), "fine-tuning did not start from the source run"
    assert not all(torch.allclose(f[k], a[k], atol=1e-6) for k in weights), "a fresh net should not equal the source run"
    missing = NetConfig.load(CFG / "sector.toml", init_from=str(tmp_path / "nowhere"), **still)
    with pytest.raises(SystemExit, match="init_from"):
        train(missing, data, tmp_path / "m", log=lambda m: None)
    # a fine-tuning run resumes from its own checkpoint, even once its source is gone
    shutil.rmtree(tmp_path / "src")
    train(tuned, data, tmp_path / "tuned", log=lambda m: None)


def test_several_sets_read_as_one_and_a_fine_tune_names_a_missing_start(tiny, tmp_path):
    from bennunet_train.levers import Arm, FrameSet, train_arm

    a, b = tiny / "data" / "sr_rr_br", tiny / "data" / "sr_rr_br_o10_se_ng"
    both = FrameSet([a, b], ("train",), 20, log=lambda _: None)
    alone = [FrameSet(d, ("train",), 10, log=lambda _: None) for d in (a, b)]
    # the limit is shared evenly, and each part is what the set alone gives
    assert len(both) == 20
    assert np.array_equal(both.images, np.concatenate([s.images for s in alone]))
    assert np.array_equal(both.sector, np.concatenate([s.sector for s in alone]))
    assert np.allclose(both.sun_cam, np.concatenate([s.sun_cam for s in alone]))
    arm = Arm({"label": "ft", "init": "e0/none", "epochs": 1, "input": "descale", "heads": "sector"}, {})
    with pytest.raises(ValueError, match=r"e0/none.*best\.pt"):
        train_arm(arm, both, both, both, tmp_path / "exp" / "ft", log=lambda _: None)


def test_flight_centres_are_joined_by_file_and_used_where_given(tiny, tmp_path):
    import csv

    from bennunet_train.levers import Arm, FrameSet, read_labels

    d = tiny / "data" / "sr_rr_br"
    rows = [r for r in read_labels(d) if r["split"] == "train"][:6]
    # an eval.csv as `bennunet eval` writes it: frames in another order, one without a shift
    out = tmp_path / "fs" / d.name / "train"
    out.mkdir(parents=True)
    given = {r["file"]: (1.5 + k, -2.0 * k) for k, r in enumerate(rows) if k != 2}
    with open(out / "eval.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["variant", "file", "dx_px", "dy_px"])
        for f in reversed([r["file"] for r in rows]):
            w.writerow(["int8", f, *(given[f] if f in given else ("", ""))])
    fs = FrameSet(d, ("train",), 6, log=lambda _: None, flight_shift=tmp_path / "fs")
    for k, r in enumerate(rows):
        if r["file"] in given:
            assert tuple(fs.flight_shift[k]) == given[r["file"]]
        else:
            assert np.isnan(fs.flight_shift[k]).all()
    # no jitter: the crop centre is the flight centre where there is one, else the label's
    arm = Arm({"label": "f", "centre": "flight", "centre_jitter_px": 0.0, "input": "descale"}, {})
    lab = Arm({"label": "l", "centre_jitter_px": 0.0, "input": "descale"}, {})
    x_f, _, _ = arm.prepare(fs, np.arange(6), 1.0, None, noise=False)
    x_l, _, _ = lab.prepare(fs, np.arange(6), 1.0, None, noise=False)
    assert torch.equal(x_f[2], x_l[2])
    assert not torch.equal(x_f[1], x_l[1])
    with pytest.raises(ValueError, match=r"val/eval\.csv: missing"):
        FrameSet(d, ("val",), 6, log=lambda _: None, flight_shift=tmp_path / "fs")
