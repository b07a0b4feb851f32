"""Experiments of the accuracy campaign (config/experiments/*.toml, docs/results.md).

`experiment CONFIG...` runs each arm of each experiment: its data set with `bennunet
dataset` (a spec plus `--set` overrides; an interrupted set is resumed, a complete one
kept), its net with `train` (resumed from its checkpoint), and a score on the held-out
test split of its own set (and of any `test_sets` it names). An arm's `init_arm` (the
label of an earlier arm) fine-tunes that arm's net; its `slug` (default: from the label)
names its directories. Results go to
<root>/<experiment>/results.json. `results` writes docs/results.md from those files, the
committed bundle's manifest and `bennunet eval` output: no number in it is typed in.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import torch

from .config import NetConfig
from .data import LabelledImages
from .export import load_trained
from .roles import ROLES
from .train import item_errors, loss_fn, metrics, run_epoch, train

ARM_KEYS = {"label", "spec", "set", "count", "test_count", "net", "train", "sector", "test_sets", "init_arm", "slug"}


class ExperimentError(ValueError):
    """A bad experiment file; the message names the file and the key."""


def slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")


def load(path: Path) -> dict:
    try:
        exp = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ExperimentError(f"{path}: {e}") from e
    for k in ("name", "title", "metric"):
        if k not in exp:
            raise ExperimentError(f"{path}: key '{k}' is missing")
    if exp.get("kind") == "levers":
        # one shared data set and [[lever]] tables (bennunet_train.levers), no [[arm]]s
        if not exp.get("lever"):
            raise ExperimentError(f"{path}: no [[lever]]")
        for k in ("dataset", "spec"):
            if k not in exp:
                raise ExperimentError(f"{path}: key '{k}' is missing")
        exp["arms"], exp["path"] = [], str(path)
        return exp
    base = exp.get("defaults", {})
    arms = []
    for i, arm in enumerate(exp.get("arm", [])):
        unknown = sorted(set(arm) - ARM_KEYS) + sorted(set(base) - ARM_KEYS)
        if unknown:
            raise ExperimentError(f"{path}: arm {i}: unknown key(s) {unknown}; known: {sorted(ARM_KEYS)}")
        a = {**base, **arm, "set": list(base.get("set", [])) + list(arm.get("set", [])), "train": {**base.get("train", {}), **arm.get("train", {})}}
        for k in ("label", "spec", "net", "count"):
            if k not in a:
                raise ExperimentError(f"{path}: arm {i}: key '{k}' is missing (in the arm or [defaults])")
        # slug: the arm's directory name, from its label unless given (a label can then be
        # reworded without orphaning the arm's data set and runs)
        a["slug"] = slug(a.get("slug", a["label"]))
        # init_arm: the label of an earlier arm whose trained net this arm fine-tunes
        if "init_arm" in a:
            earlier = {b["label"]: b["slug"] for b in arms}
            if a["init_arm"] not in earlier:
                raise ExperimentError(f"{path}: arm {i}: key 'init_arm': '{a['init_arm']}' is not the label of an earlier arm")
            a["init_slug"] = earlier[a["init_arm"]]
        arms.append(a)
    if not arms and exp.get("kind", "train") != "bundle":
        raise ExperimentError(f"{path}: no [[arm]]")
    exp["arms"] = arms
    exp["path"] = str(path)
    return exp


def arm_name(exp_name: str, arm_slug: str) -> str:
    """An arm's data set and run are named <experiment>_<slug>."""
    return f"{exp_name}_{arm_slug}"


def set_dir_name(arm: dict, exp_name: str) -> str:
    """A regional set (an arm with a sector) is written as <name>_sNN."""
    name = arm_name(exp_name, arm["slug"])
    return f"{name}_s{int(arm['sector']):02}" if "sector" in arm else name


def make_dataset(arm: dict, exp_name: str, data_dir: Path, bennunet: str, log) -> Path:
    name = arm_name(exp_name, arm["slug"])
    d = data_dir / set_dir_name(arm, exp_name)
    m = d / "manifest.json"
    if m.exists() and json.loads(m.read_text()).get("status") == "complete":
        return d
    cmd = [bennunet, "dataset", arm["spec"], "--out", str(data_dir), "--count", str(arm["count"]), "--set", f'name="{name}"']
    if "test_count" in arm:
        cmd += ["--test-count", str(arm["test_count"])]
    if "sector" in arm:
        cmd += ["--set", 'kind="regional"', "--set", f"regional.sectors=[{int(arm['sector'])}]"]
    for s in arm["set"]:
        cmd += ["--set", s]
    if d.exists():
        cmd.append("--resume")
    log("$ " + " ".join(cmd))
    subprocess.run(cmd, check=True)
    return d


def score(run_dir: Path, set_dir: Path, split: str = "test") -> dict:
    """Metrics of a trained run on a split of a set (default: the held-out test split),
    in the units of `train.metrics` plus percentiles and, for position, % of range."""
    summary = json.loads((run_dir / "summary.json").read_text())
    model = load_trained(run_dir, summary)
    role = summary["role"]
    ds = LabelledImages(set_dir, (split,), role, summary["input_size"], scaling=summary["scaling"], normalisation=summary.get("normalisation", "unit"))
    _, p, t = run_epoch(model, torch.utils.data.DataLoader(ds, batch_size=128), loss_fn(role), None, "cpu")
    out = {"images": len(ds), **metrics(role, p, t, ds)}
    rows = [it[-1] for it in ds.items]
    e = item_errors(role, p, t, ds)
    spec = ROLES[role]
    if spec.scores:
        out.update(spec.scores(e, rows))
    if spec.classifier:
        pred = p.argmax(1).numpy()
        lat = np.array([float(r["lat_deg"]) for r in rows])
        lon = np.array([float(r["lon_deg"]) for r in rows])
        out["confusion"] = np.bincount(t.numpy() * 32 + pred, minlength=32 * 32).reshape(32, 32).tolist()
        out["errors"] = [[float(a), float(o), bool(c)] for a, o, c in zip(lat, lon, pred == t.numpy())]
    return out


def run(path: Path, root: Path, bennunet: str, log=print) -> dict:
    exp = load(path)
    base = root / exp["name"]
    kind = exp.get("kind", "train")
    if kind == "bundle":
        log(f"{exp['name']}: read from {exp['bundle']}/manifest.toml when the report is written; nothing to run")
        return {}
    if kind == "eval":
        return run_eval(exp, base, bennunet, log)
    if kind == "levers":
        from .levers import run_levers

        return run_levers(exp, root, log)
    data_dir, runs = base / "datasets", base / "runs"
    res_path = base / "results.json"
    results = json.loads(res_path.read_text()) if res_path.exists() else {}
    for arm in exp["arms"]:
        set_dir = make_dataset(arm, exp["name"], data_dir, bennunet, log)
        over = dict(arm["train"])
        if "sector" in arm:
            over["sector"] = int(arm["sector"])
        if "init_arm" in arm:
            over["init_from"] = str(runs / arm_name(exp["name"], arm["init_slug"]))
        cfg = NetConfig.load(Path(arm["net"]), dataset=set_dir.name, **over)
        cfg.name = arm_name(exp["name"], arm["slug"])
        summary = train(cfg, data_dir, runs, log=log)
        run_dir = runs / cfg.name
        entry = {"label": arm["label"], "dataset": set_dir.name, "net": arm["net"], "train": over, "set": arm["set"],
                 "train_images": summary["train_images"], "best_epoch": summary["best_epoch"], "macs": summary["macs"],
                 "params": summary["params"], "val": summary["val"], "test": {set_dir.name: score(run_dir, set_dir)},
                 "curves": str(run_dir / "curves.csv")}
        for other in arm.get("test_sets", []):
            o = make_dataset({**arm, **other, "set": arm["set"] + other.get("set", []), "slug": slug(other["label"])}, exp["name"], data_dir, bennunet, log)
            entry["test"][o.name] = score(run_dir, o)
        results[arm["slug"]] = entry
        res_path.parent.mkdir(parents=True, exist_ok=True)
        res_path.write_text(json.dumps(results))
        t = entry["test"][set_dir.name]
        log(f"{exp['name']} / {arm['label']}: test " + ", ".join(f"{k} {v:.4g}" for k, v in t.items() if isinstance(v, float)))
    return results


def run_eval(exp: dict, base: Path, bennunet: str, log) -> dict:
    """`bennunet eval` of the bundle on the arm's test frames and on the real frames."""
    arm = exp["arms"][0]
    set_dir = make_dataset(arm, exp["name"], base / "datasets", bennunet, log)
    out = base / "eval"
    cmd = [bennunet, "eval", "--models", exp["bundle"], "--data", str(set_dir), "--limit", str(exp.get("limit", 300)), "--precision", "both", "--real", "--out", str(out)]
    log("$ " + " ".join(cmd))
    subprocess.run(cmd, check=True)
    results = {"command": " ".join(cmd), "summary": json.loads((out / "summary.json").read_text()), "eval_dir": str(out)}
    (base / "results.json").write_text(json.dumps(results))
    return results


def main(argv=None):
    p = argparse.ArgumentParser(prog="bennunet-experiment", description="Run accuracy-campaign experiments (resumable).")
    p.add_argument("configs", type=Path, nargs="+", help="config/experiments/<name>.toml")
    p.add_argument("--root", type=Path, default=Path("data/experiments"), help="where data sets, runs and results go")
    p.add_argument("--bennunet", default="target/release/bennunet", help="the bennunet binary that makes the data sets")
    a = p.parse_args(argv)
    if not Path(a.bennunet).exists():
        sys.exit(f"{a.bennunet}: not found; build it with `cargo build --release` or pass --bennunet")
    for c in a.configs:
        try:
            run(c, a.root, a.bennunet)
        except ExperimentError as e:
            sys.exit(str(e))
