"""The model bundle: ONNX files plus models/manifest.toml, the only thing the flight side
reads (contract in docs/models.md)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from . import __version__

FORMAT = 1


def sha256(p: Path) -> str:
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r} to TOML")


def entry(path: Path, summary: dict, role: str, quantization: str, inputs: list, outputs: list, float_path: Path | None = None) -> dict:
    name = path.name.removesuffix(".onnx").removesuffix(".int8")
    e = {
        "name": name,
        "role": role,
        "file": path.name,
        "sha256": sha256(path),
        "sector": summary.get("sector") if summary.get("sector") is not None else -1,
        "input_size": summary["input_size"],
        "source_size": summary["image_size"],
        "normalisation": summary.get("normalisation", "unit"),
        "inputs": inputs,
        "outputs": outputs,
        "output_scale": summary["scaling"].get("output_scale", []),
        "output_offset": summary["scaling"].get("output_offset", []),
        "quantization": quantization,
        "arch": summary["arch"],
        "width": summary.get("width", 16),
        "macs": summary["macs"],
        "params": summary["params"],
        "dataset": summary["dataset"],
        "dataset_seed": summary["dataset_seed"],
        "seed": summary["seed"],
        "frames": summary.get("frames", 1),
        "metrics": summary.get("val", {}),
    }
    if float_path is not None:
        e["float_file"] = str(Path(float_path).relative_to(Path(path).parent))
        e["float_sha256"] = sha256(float_path)
    return e


def write_manifest(out_dir: Path, nets: list[dict]) -> Path:
    lines = [f"# bennunet model bundle, written by bennunet_train {__version__}; contract in docs/models.md", f"format = {FORMAT}", ""]
    for n in sorted(nets, key=lambda n: (n["role"], n["sector"], n["name"])):
        lines.append("[[net]]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in n.items()]
        lines.append("")
    p = Path(out_dir) / "manifest.toml"
    p.write_text("\n".join(lines))
    return p
