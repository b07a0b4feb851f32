"""ONNX export (opset 17, fixed shapes), checked against onnxruntime, and int8 static
quantization in onnxruntime's QOperator format restricted to Conv and MatMul."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import torch

from .models import Embed, TimeDistributed, build, fold_batchnorm

OPSET = 17


def load_trained(run_dir: Path, summary: dict) -> torch.nn.Module:
    model = build(summary["role"], summary["arch"], summary["input_size"], summary.get("width", 16))
    ck = torch.load(Path(run_dir) / "best.pt", map_location="cpu", weights_only=False)
    model.load_state_dict(ck["model"])
    return model.eval()


def graphs(model: torch.nn.Module, summary: dict):
    """(suffix, module, example inputs, input names, output names) of each exported graph."""
    s = summary["input_size"]
    model = fold_batchnorm(copy.deepcopy(model)).eval()
    img = torch.zeros(1, 1, s, s)
    if isinstance(model, TimeDistributed):
        h = model.step.hidden
        f = model.cnn.features
        return [("cnn", Embed(model.cnn).eval(), (img,), ["image"], ["features"]),
                ("gru", model.step.eval(), (torch.zeros(1, f), torch.zeros(1, h)), ["features", "state"], ["logits", "next_state"])]
    return [("", model, (img,), ["image"], ["output"])]


def export(model: torch.nn.Module, summary: dict, out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for suffix, mod, ex, ins, outs in graphs(model, summary):
        name = summary["name"] + (f"_{suffix}" if suffix else "")
        p = out_dir / f"{name}.onnx"
        kwargs = dict(input_names=ins, output_names=outs, opset_version=OPSET, do_constant_folding=True)
        try:
            torch.onnx.export(mod, ex, str(p), dynamo=False, **kwargs)
        except TypeError:  # older torch without the dynamo switch
            torch.onnx.export(mod, ex, str(p), **kwargs)
        check_against_onnxruntime(mod, p, ex, ins)
        paths.append(p)
    return paths


def check_against_onnxruntime(mod, path: Path, example, names, tol: float = 1e-4, trials: int = 3) -> float:
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(trials):
        xs = [torch.from_numpy(rng.random(e.shape, dtype=np.float32)) for e in example]
        with torch.no_grad():
            want = mod(*xs)
        want = [w.numpy() for w in (want if isinstance(want, tuple) else (want,))]
        got = sess.run(None, {n: x.numpy() for n, x in zip(names, xs)})
        worst = max(worst, max(float(np.abs(a - b).max()) for a, b in zip(got, want)))
    if worst > tol:
        raise RuntimeError(f"{path}: onnxruntime differs from PyTorch by {worst:.3g} (> {tol})")
    return worst


def quantize(fp32: Path, out: Path, calibration: np.ndarray, input_name: str = "image") -> Path:
    """Static QOperator 8-bit quantization of Conv and MatMul, uint8 activations and uint8
    weights (tract needs the same type on both sides of QLinearConv), calibrated
    on `calibration` (N, 1, H, W) float32 images from the training split."""
    from onnxruntime.quantization import CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType, quantize_static

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter({input_name: c[None].astype(np.float32)} for c in calibration)

        def get_next(self):
            return next(self.it, None)

    # Activation ranges from the 99.99th percentile of the calibration histograms, not the
    # min/max: one outlier frame no longer stretches a layer's range (measured on the
    # shift net, 40k set: min/max 21.7 px vs float 19.7; percentile 19.5).
    # ReLU is quantized too, so onnxruntime folds it into the quantized convolutions and
    # tract's plan keeps activations in u8 between layers instead of dequantizing around a
    # float ReLU (measured: shift net under qemu-aarch64 48.4 -> 31.7 ms, 19.23 -> 19.46 px).
    # Symmetric weights (zero point 128) spare tract the weight-side zero-point sums
    # (compact 112 px net under qemu-aarch64: 17.5 -> 16.3 ms; docs/models.md).
    quantize_static(str(fp32), str(out), Reader(), quant_format=QuantFormat.QOperator, op_types_to_quantize=["Conv", "MatMul", "Relu"],
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QUInt8, per_channel=False,
                    calibrate_method=CalibrationMethod.Percentile, extra_options={"CalibPercentile": 99.99, "WeightSymmetric": True})
    return out
