"""A committed trunk bundle's weights as a training run to start from.

The bundles in models/ carry int8 ONNX files only (their float twins and the PyTorch runs
stay out of the repository), so a fine-tune of the flown bundle needs its weights back:
each QLinearConv / QLinearMatMul weight dequantised ((q - zero point) x scale), each int32
bias times its input and weight scales, into the arm's `SectorHeadNet`. The exported
graphs have the batch norms folded into the convolutions, so each BatchNorm2d comes back as
the identity with the folded bias as its shift; an arm that starts from a recovered run
keeps its batch norms frozen (`freeze_bn = true`), i.e. trains them as the affine layers
they are. Written as `<out>/best.pt` and `<out>/result.json` (its range constant K from the
manifest), which an arm names with `init`:

    training/py -m bennunet_train recover-trunk models/trunk --out data/experiments/recovered/<name>

(a bundle of an earlier commit: `git archive <rev> models/trunk | tar -x -C <dir>` first).
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper

from .levers import SectorHeadNet

EPS = 1e-5  # BatchNorm2d's default eps: a running variance of 1 - EPS divides by 1


def _inits(model: onnx.ModelProto) -> dict[str, np.ndarray]:
    return {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}


def _deq(init: dict, q: str, scale: str, zp: str) -> np.ndarray:
    s, z = init[scale].astype(np.float64), init[zp].astype(np.float64)
    w = init[q].astype(np.float64)
    if s.ndim == 1 and s.size > 1:  # per output channel
        shape = (-1,) + (1,) * (w.ndim - 1)
        return (w - z.reshape(shape)) * s.reshape(shape)
    return (w - z) * s


def conv_layers(path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """(weight, bias) of each QLinearConv of a trunk graph, in order, as float."""
    m = onnx.load(str(path))
    init = _inits(m)
    out = []
    for n in m.graph.node:
        if n.op_type != "QLinearConv":
            continue
        _x, xs, _xz, w, ws, wz, _ys, _yz, *b = n.input
        weight = _deq(init, w, ws, wz)
        scale = init[xs].astype(np.float64) * init[ws].astype(np.float64)
        bias = init[b[0]].astype(np.float64) * scale if b else np.zeros(weight.shape[0])
        out.append((weight, bias))
    if not out:
        raise ValueError(f"{path}: no QLinearConv node; recover-trunk reads int8 QOperator trunk graphs")
    return out


def dense_layers(path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """(weight (in, out), bias) of each QLinearMatMul + Add of a head graph, in order."""
    m = onnx.load(str(path))
    init = _inits(m)
    mats, biases = [], []
    for n in m.graph.node:
        if n.op_type == "QLinearMatMul":
            _a, _as, _az, b, bs, bz, _ys, _yz = n.input
            if init[bs].size != 1:
                raise ValueError(f"{path}: per-channel weight scales on '{b}'; recover-trunk reads per-tensor heads only")
            mats.append(_deq(init, b, bs, bz))
        elif n.op_type == "Add":
            biases.append(next(init[i] for i in n.input if i in init).astype(np.float64))
    if len(mats) != 2 or len(biases) != 2:
        raise ValueError(f"{path}: {len(mats)} QLinearMatMul and {len(biases)} bias Add nodes; a trunk head has 2 of each")
    return list(zip(mats, biases))


def recover(bundle: Path) -> tuple[SectorHeadNet, dict]:
    """The bundle's trunk and heads as a float `SectorHeadNet` (eval mode) and its trunk entry."""
    man = tomllib.loads((bundle / "manifest.toml").read_text())
    nets = {n["name"]: n for n in man.get("net", [])}
    if "trunk" not in nets or "sector_head" not in nets:
        raise ValueError(f"{bundle / 'manifest.toml'}: not a trunk bundle (needs nets 'trunk' and 'sector_head')")
    trunk = nets["trunk"]
    head_in = nets["sector_head"]["inputs"][1:]
    n_aux = (1 if "log_radius" in head_in else 0) + (3 if "sun_cam" in head_in else 0)
    width = int(trunk["width"])
    model = SectorHeadNet(width, n_aux)
    convs = conv_layers(bundle / trunk["file"])
    if len(convs) != len(model.convs):
        raise ValueError(f"{bundle / trunk['file']}: {len(convs)} convolutions, the width-{width} trunk has {len(model.convs)}")
    with torch.no_grad():
        for stage, (w, b) in zip(model.convs, convs):
            conv, bn = stage[0], stage[1]
            if tuple(conv.weight.shape) != w.shape:
                raise ValueError(f"{bundle / trunk['file']}: weight {w.shape}, the trunk expects {tuple(conv.weight.shape)}")
            conv.weight.copy_(torch.from_numpy(w))
            bn.weight.fill_(1.0); bn.bias.copy_(torch.from_numpy(b))
            bn.running_mean.zero_(); bn.running_var.fill_(1.0 - EPS)
        (w1, b1), (w2, b2) = dense_layers(bundle / nets["sector_head"]["file"])
        model.fc1.weight.copy_(torch.from_numpy(w1.T)); model.fc1.bias.copy_(torch.from_numpy(b1))
        model.head.weight.copy_(torch.from_numpy(w2.T)); model.head.bias.copy_(torch.from_numpy(b2))
        for s in range(32):
            name = f"position_head_s{s:02d}"
            if name not in nets:
                raise ValueError(f"{bundle / 'manifest.toml'}: no net '{name}'")
            (w1, b1), (w2, b2) = dense_layers(bundle / nets[name]["file"])
            model.w1[s].copy_(torch.from_numpy(w1)); model.b1[s].copy_(torch.from_numpy(b1))
            model.w2[s].copy_(torch.from_numpy(w2)); model.b2[s].copy_(torch.from_numpy(b2))
    return model.eval(), trunk


def main(argv=None):
    ap = argparse.ArgumentParser(prog="bennunet_train recover-trunk", description=__doc__.split("\n\n")[0])
    ap.add_argument("bundle", type=Path)
    ap.add_argument("--out", type=Path, required=True, help="the run folder to write (best.pt, result.json)")
    a = ap.parse_args(argv)
    model, trunk = recover(a.bundle)
    a.out.mkdir(parents=True, exist_ok=True)
    torch.save(model.state_dict(), a.out / "best.pt")
    d = trunk["descale"]
    # the crop blur it was trained on: an arm that starts here with another is warned
    (a.out / "result.json").write_text(json.dumps({"label": f"recovered from {a.bundle}", "k_range": float(d["range_k_m_px"]),
                                                    "width": int(trunk["width"]), "crop_blur_px": float(d.get("blur_sigma_px", 0.0)),
                                                    "recovered_from": str(a.bundle)}))
    print(f"{a.bundle}: width-{trunk['width']} trunk, 32 heads -> {a.out / 'best.pt'} (K = {d['range_k_m_px']:.0f} m px)")


if __name__ == "__main__":
    main(sys.argv[1:])
