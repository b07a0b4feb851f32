"""Export a trained trunk arm (`levers.SectorHeadNet`, experiment 13) as a trunk bundle
that the flight side runs (docs/models.md "Trunk bundles"): the shift net of a base
bundle, then

- `trunk`: the convolutions (batch norm folded) on the de-scaled crop -> flattened features;
- `sector_head`: the features and the aux inputs -> 32 sector logits;
- `position_head_sNN`: per sector, the same vector -> direction (3) and log-range residual;

each int8 (onnxruntime QOperator, calibrated on the set's training split) with its float
twin under `float/`, and the manifest entries that say how the de-scale crops
(`descale`), which aux inputs the heads take (`inputs`: the onboard assumptions) and the
frames' roll range (`roll_deg`, north-up). Every net's int8 output is compared with its
float twin on the held-out test split and the figures go into its `metrics`.

    training/py -m bennunet_train export-trunk config/experiments/e13_sector_heads.toml --arm heads_overlap10_e24 \\
        --root data/experiments --base models --out data/experiments/bundle8
"""

from __future__ import annotations

import argparse
import copy
import json
import shutil
import sys
import tomllib
from pathlib import Path

import numpy as np
import torch
from torch import nn

from . import __version__
from .bundle import entry, write_manifest
from .export import check_against_onnxruntime, quantize
from .levers import K_FOV_DEG, SIZE, Arm, FrameSet, flight_shift_dir, set_dirs
from .models import Dense, count_macs, fold_batchnorm

THRESHOLD, MARGIN, RADIUS_REF = 0.12, 1.15, 64.0


class Trunk(nn.Module):
    def __init__(self, convs):
        super().__init__()
        self.convs = convs

    def forward(self, x):
        return torch.flatten(self.convs(x), 1)


class Head(nn.Module):
    """Dense -> ReLU -> Dense on the features + aux vector."""

    def __init__(self, w1, b1, w2, b2):
        super().__init__()
        self.fc1 = Dense(w1.shape[0], w1.shape[1])
        self.fc2 = Dense(w2.shape[0], w2.shape[1])
        with torch.no_grad():
            self.fc1.weight.copy_(w1.t()); self.fc1.bias.copy_(b1)
            self.fc2.weight.copy_(w2.t()); self.fc2.bias.copy_(b2)

    def forward(self, f):
        return self.fc2(torch.relu(self.fc1(f)))


def load_arm(config: Path, slug: str, root: Path):
    exp = tomllib.loads(config.read_text())
    levers = [c for c in exp["lever"] if (c.get("slug") or "") == slug]
    if not levers:
        raise ValueError(f"{config}: no [[lever]] with slug '{slug}'; known: {[c.get('slug') for c in exp['lever']]}")
    arm = Arm(levers[0], exp.get("defaults", {}))
    if arm.heads != "sector" or arm.input != "descale":
        raise ValueError(f"arm '{slug}': a trunk bundle needs heads = 'sector' and input = 'descale'")
    run = root / exp["name"] / slug
    for f in ("best.pt", "result.json"):
        if not (run / f).exists():
            raise ValueError(f"{run / f}: missing; train the arm first: training/py -m bennunet_train experiment {config} --root {root}")
    model = arm.model()
    model.load_state_dict(torch.load(run / "best.pt", map_location="cpu"))
    model.eval()
    res = json.loads((run / "result.json").read_text())
    return exp, arm, model, res, set_dirs(exp, root)


def onnx_export(mod, example, path: Path, ins, outs):
    kwargs = dict(input_names=ins, output_names=outs, opset_version=17, do_constant_folding=True)
    try:
        torch.onnx.export(mod, example, str(path), dynamo=False, **kwargs)
    except TypeError:
        torch.onnx.export(mod, example, str(path), **kwargs)
    check_against_onnxruntime(mod, path, example, ins)


def run_onnx(path: Path, name: str, x: np.ndarray) -> np.ndarray:
    import onnxruntime as ort

    s = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return np.concatenate([s.run(None, {name: x[i:i + 1]})[0] for i in range(len(x))])


def inputs_of(arm: Arm, fs: FrameSet, k_range: float, limit: int, seed: int):
    """Crops, aux vectors and log-range bases of the first `limit` frames (seeded jitter)."""
    idx = np.arange(min(limit, len(fs)))
    x, aux, base = arm.prepare(fs, idx, k_range, np.random.default_rng(seed), noise=False)
    return idx, x.cpu(), aux.cpu(), base.cpu()


def export_trunk(config: Path, slug: str, root: Path, base: Path, out: Path, calib: int = 256, test_limit: int = 500, log=print) -> Path:
    exp, arm, model, res, set_dir = load_arm(config, slug, root)
    k_range = float(res["k_range"])
    out.mkdir(parents=True, exist_ok=True)
    (out / "float").mkdir(exist_ok=True)
    base_manifest = tomllib.loads((base / "manifest.toml").read_text())
    shift = [n for n in base_manifest["net"] if n["role"] == "shift"]
    if len(shift) != 1:
        raise ValueError(f"{base}/manifest.toml: {len(shift)} shift nets, need exactly 1")
    shift = dict(shift[0])
    shutil.copy2(base / shift["file"], out / shift["file"])
    if shift.get("float_file") and (base / shift["float_file"]).exists():
        shutil.copy2(base / shift["float_file"], out / shift["float_file"])

    fl = flight_shift_dir(exp)
    train = FrameSet(set_dir, ("train",), calib, log, fl)
    test = FrameSet(set_dir, ("test",), test_limit, log, fl)
    # the range constant K is stated at K_FOV_DEG's focal length (K = f R; levers.FrameSet
    # scales it per frame): the manifest names that field of view, so the flight side
    # rescales K for each camera's focal length, and frames of several cameras may train one arm
    folded = fold_batchnorm(copy.deepcopy(model)).eval()
    trunk = Trunk(folded.convs).eval()
    _, xc, auxc, _ = inputs_of(arm, train, k_range, calib, 1)
    idx, xt, auxt, base_t = inputs_of(arm, test, k_range, test_limit, 12345)
    with torch.no_grad():
        fc = torch.cat([trunk(xc), auxc], 1)
        ft = torch.cat([trunk(xt), auxt], 1)
    n_feat = fc.shape[1] - auxc.shape[1]
    aux_names = (["log_radius"] if arm.input == "descale" else []) + (["sun_cam"] if arm.sun else [])
    roll = [-2.0, 2.0]
    summary = {"input_size": SIZE, "image_size": test.size, "normalisation": "peak", "arch": "compact", "width": arm.width,
               "dataset": "+".join(d.name for d in set_dir), "dataset_seed": int(json.loads((set_dir[0] / "manifest.json").read_text()).get("seed", 0)), "seed": arm.seed,
               "scaling": {}}
    entries = [shift]

    def emit(name, role, mod, example, ins, outs, calib_x, test_x, sector=-1, extra=None):
        fp = out / "float" / f"{name}.onnx"
        onnx_export(mod, (example,), fp, [ins[0]], outs)
        q = quantize(fp, out / f"{name}.int8.onnx", calib_x.numpy().astype(np.float32), input_name=ins[0])
        a, b = run_onnx(fp, ins[0], test_x.numpy()), run_onnx(q, ins[0], test_x.numpy())
        rel = float(np.abs(a - b).mean() / (np.abs(a).mean() + 1e-12))
        macs, n_params = count_macs(mod, tuple(example.shape[1:]))
        e = entry(q, {**summary, "sector": sector, "macs": macs, "params": n_params, "val": {"int8_vs_float_mean_abs_rel": rel}}, role,
                  "int8-qoperator", ins, outs, fp)
        e["roll_deg"] = roll
        if extra:
            e.update(extra)
        entries.append(e)
        log(f"  {name}: int8 vs float mean |diff| {100 * rel:.2f} % of the mean |output|")
        return a, b

    emit("trunk", "trunk", trunk, torch.zeros(1, 1, SIZE, SIZE), ["descaled_crop"], ["features"], xc, xt,
         extra={"descale": {"threshold": THRESHOLD, "margin": MARGIN, "radius_ref_px": RADIUS_REF, "range_k_m_px": k_range,
                             "fov_deg": K_FOV_DEG, **({"blur_sigma_px": arm.blur} if arm.blur else {})}})
    sector_head = nn.Sequential(folded.fc1, nn.ReLU(), folded.head).eval()
    la, lb = emit("sector_head", "sector_head", sector_head, torch.zeros(1, fc.shape[1]), ["features", *aux_names], ["logits"], fc, ft)
    truth = test.sector[idx]
    log(f"  sector head on {len(idx)} test frames: top-1 float {np.mean(la.argmax(1) == truth):.3f}, int8 {np.mean(lb.argmax(1) == truth):.3f}")
    errs = {"float": [], "int8": []}
    for s in range(32):
        h = Head(model.w1[s].detach(), model.b1[s].detach(), model.w2[s].detach(), model.b2[s].detach()).eval()
        pa, pb = emit(f"position_head_s{s:02d}", "position_head", h, torch.zeros(1, fc.shape[1]), ["features", *aux_names], ["direction_log_range"], fc, ft, sector=s)
        sel = truth == s
        for k, o in (("float", pa), ("int8", pb)):
            d = o[sel, :3] / np.linalg.norm(o[sel, :3], axis=1, keepdims=True)
            p = d * np.exp(base_t.numpy()[sel] + o[sel, 3])[:, None]
            t = test.direction[idx][sel] * test.range[idx][sel, None]
            errs[k] += list(np.linalg.norm(p - t, axis=1) / test.range[idx][sel] * 100)
    log(f"  position heads (true sector) on {len(idx)} test frames: median float {np.median(errs['float']):.2f} %, int8 {np.median(errs['int8']):.2f} % of range")
    write_manifest(out, entries)
    (out / "export.json").write_text(json.dumps({"config": str(config), "arm": slug, "k_range": k_range, "writer": __version__,
                                                 "test_frames": int(len(idx)),
                                                 "sector_top1": {"float": float(np.mean(la.argmax(1) == truth)), "int8": float(np.mean(lb.argmax(1) == truth))},
                                                 "true_sector_median_pct": {k: float(np.median(v)) for k, v in errs.items()}}, indent=1))
    log(f"bundle written to {out} ({sum(f.stat().st_size for f in out.glob('*.onnx')) / 1e6:.2f} MB of int8 files)")
    return out


def main(argv=None):
    p = argparse.ArgumentParser(prog="bennunet_train export-trunk", description=__doc__.split("\n\n")[0])
    p.add_argument("config", type=Path, help="the experiment config (config/experiments/e13_sector_heads.toml)")
    p.add_argument("--arm", required=True, help="the arm's slug (its run under <root>/<name>/<slug>)")
    p.add_argument("--root", type=Path, default=Path("data/experiments"))
    p.add_argument("--base", type=Path, default=Path("models"), help="the bundle whose shift net is kept")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--calibration", type=int, default=256)
    p.add_argument("--test-limit", type=int, default=500)
    a = p.parse_args(argv)
    export_trunk(a.config, a.arm, a.root, a.base, a.out, a.calibration, a.test_limit)


if __name__ == "__main__":
    main(sys.argv[1:])
