"""Command-line entry points: train-suite (every net of the bundle in dependency order,
resumable), export (float ONNX + int8), and the bundle manifest."""

from __future__ import annotations

import argparse
import json
import tomllib
from pathlib import Path

import numpy as np

from . import bundle
from .config import NetConfig
from .data import LabelledImages
from .export import export, load_trained, quantize
from .roles import ROLES
from .train import train


def onnx_eval(path: Path, ds: LabelledImages, role: str) -> dict:
    """Metrics of an ONNX single-frame net on a data set (onnxruntime, CPU)."""
    import onnxruntime as ort
    import torch

    from .train import metrics

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    preds, targets = [], []
    for i in range(len(ds)):
        x, y = ds[i]
        preds.append(sess.run(None, {"image": x[None].numpy()})[0][0])
        targets.append(y.numpy())
    return metrics(role, torch.tensor(np.array(preds)), torch.tensor(np.array(targets)), ds)


def roll_window(manifest: dict) -> list[float]:
    """The roll range (deg) of a data set's frames, from its manifest: the spec's
    augment.roll_deg, [0, 0] without rotation. The estimator de-rotates frames to north-up
    for nets trained on a window narrower than a turn (docs/estimator.md)."""
    r = manifest["spec"].get("augment", {}).get("roll_deg")
    return [float(r[0]), float(r[1])] if r else [0.0, 0.0]


def export_net(run_dir: Path, data_root: Path, out_dir: Path, calib: int = 256, log=print) -> list[dict]:
    """Float ONNX, int8 ONNX (single-frame nets and the TD CNN), manifest entries."""
    summary = json.loads((run_dir / "summary.json").read_text())
    model = load_trained(run_dir, summary)
    fp32 = export(model, summary, out_dir / "float")
    set_dir = Path(data_root) / summary["dataset"]
    role = summary["role"]
    s = summary["input_size"]
    norm = summary.get("normalisation", "unit")
    entries = []
    if ROLES[role].sequence:
        cnn, gru = fp32
        train_ds = LabelledImages(set_dir, ("train",), "sector", s, max_items=calib, normalisation=norm)
        q = quantize(cnn, out_dir / f"{cnn.stem}.int8.onnx", train_ds.images[:calib, None].astype(np.float32) / 255.0)
        entries.append(bundle.entry(q, summary, "sector_td_cnn", "int8-qoperator", ["image"], ["features"], float_path=cnn))
        g = out_dir / gru.name
        g.write_bytes(gru.read_bytes())
        entries.append(bundle.entry(g, summary, "sector_td_gru", "float32", ["features", "state"], ["logits", "next_state"], float_path=gru))
    else:
        (f,) = fp32
        train_ds = LabelledImages(set_dir, ("train",), role, s, max_items=calib, normalisation=norm)
        q = quantize(f, out_dir / f"{f.stem}.int8.onnx", train_ds.images[:calib, None].astype(np.float32) / 255.0)
        val = LabelledImages(set_dir, ("val",), role, s, scaling=summary["scaling"], normalisation=norm)
        mf, mq = onnx_eval(f, val, role), onnx_eval(q, val, role)
        log(f"{summary['name']}: float {mf} int8 {mq}")
        e = bundle.entry(q, summary, role, "int8-qoperator", ["image"], ["output"], float_path=f)
        e["metrics"] = {**{f"float_{k}": v for k, v in mf.items()}, **{f"int8_{k}": v for k, v in mq.items()}}
        entries.append(e)
    for e in entries:
        e["roll_deg"] = roll_window(train_ds.manifest)
    return entries


def suite_items(suite_path: Path) -> list[dict]:
    """A suite's [[net]] items, each `config` resolved against the file that names it. With
    `base = "<suite>.toml"` the items are the base suite's, each item here that names the
    same config laid over it key by key (items for other configs are added): a suite that
    continues another states only what it changes."""
    suite_path = Path(suite_path)
    suite = tomllib.loads(suite_path.read_text())
    items = [{**i, "config": str(suite_path.parent / i["config"])} for i in suite.get("net", [])]
    if "base" not in suite:
        return items
    over = {Path(i["config"]).resolve(): i for i in items}
    merged = []
    for b in suite_items(suite_path.parent / suite["base"]):
        merged.append({**b, **over.pop(Path(b["config"]).resolve(), {})})
    return merged + list(over.values())


def expand_suite(suite_path: Path, overrides: dict) -> list[NetConfig]:
    cfgs = []
    for item in suite_items(suite_path):
        path = Path(item["config"])
        sectors = item.get("sectors", [None])
        # keys beside config/sectors override the net config (command-line overrides win)
        local = {k: v for k, v in item.items() if k not in ("config", "sectors")}
        for sector in sectors:
            cfg = NetConfig.load(path, sector=sector, **{**local, **{k: v for k, v in overrides.items() if v is not None}})
            if sector is not None:
                cfg.name = f"{cfg.name}_s{sector:02}"
            cfgs.append(cfg)
    return cfgs


def main_suite(argv=None):
    p = argparse.ArgumentParser(prog="bennunet-train-suite", description="Train, export and quantize every net of the bundle, in dependency order; resumable.")
    p.add_argument("suite", type=Path, nargs="?", default=Path("config/training/suite.toml"))
    p.add_argument("--data", type=Path, default=Path("data/datasets"))
    p.add_argument("--runs", type=Path, default=Path("data/training"))
    p.add_argument("--bundle", type=Path, default=Path("models"))
    p.add_argument("--epochs", type=int)
    p.add_argument("--max-train", type=int)
    p.add_argument("--input-size", type=int)
    p.add_argument("--device")
    a = p.parse_args(argv)
    cfgs = expand_suite(a.suite, {"epochs": a.epochs, "max_train": a.max_train, "input_size": a.input_size})
    entries = []
    for k, cfg in enumerate(cfgs):
        run = a.runs / cfg.name
        done = (run / "summary.json").exists()
        print(f"[{k + 1}/{len(cfgs)}] {cfg.name}: {'checkpoint current, skipped' if done else 'training'}", flush=True)
        if not done:
            train(cfg, a.data, a.runs, a.device)
        entries += export_net(run, a.data, a.bundle)
    m = bundle.write_manifest(a.bundle, entries)
    total = sum((a.bundle / e["file"]).stat().st_size for e in entries)
    print(f"wrote {m} ({len(entries)} nets, {total / 1e6:.2f} MB of int8 ONNX; float models under {a.bundle / 'float'})")


def main_export(argv=None):
    p = argparse.ArgumentParser(prog="bennunet-export", description="Export a trained run to float and int8 ONNX and add it to a bundle manifest.")
    p.add_argument("runs", type=Path, nargs="+", help="run directories (data/training/<name>)")
    p.add_argument("--data", type=Path, default=Path("data/datasets"))
    p.add_argument("--bundle", type=Path, default=Path("models"))
    p.add_argument("--replace", action="store_true", help="start a new manifest instead of replacing these nets in the existing one")
    a = p.parse_args(argv)
    new = [e for r in a.runs for e in export_net(r, a.data, a.bundle)]
    old = []
    mpath = a.bundle / "manifest.toml"
    if mpath.exists() and not a.replace:
        names = {e["name"] for e in new}
        old = [n for n in tomllib.loads(mpath.read_text()).get("net", []) if n["name"] not in names]
    print(bundle.write_manifest(a.bundle, old + new))


def main_quantize(argv=None):
    p = argparse.ArgumentParser(prog="bennunet-quantize", description="Quantize a float single-frame ONNX net to int8 (QOperator Conv/MatMul), calibrated on a data set's training split.")
    p.add_argument("model", type=Path)
    p.add_argument("--data", type=Path, required=True, help="data set directory (data/datasets/<name>)")
    p.add_argument("--input-size", type=int, required=True)
    p.add_argument("--out", type=Path, help="default: <model>.int8.onnx")
    p.add_argument("--calibration", type=int, default=64)
    p.add_argument("--normalisation", choices=("unit", "peak"), default="unit", help="the net's input normalisation (docs/models.md)")
    a = p.parse_args(argv)
    ds = LabelledImages(a.data, ("train",), "sector", a.input_size, max_items=a.calibration, normalisation=a.normalisation)
    out = a.out or a.model.with_suffix(".int8.onnx")
    quantize(a.model, out, ds.images[:, None].astype(np.float32) / 255.0)
    print(out)
