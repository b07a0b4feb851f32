"""Markdown summary of a bundle's manifest: `python -m bennunet_train.report models`."""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path


def fmt(v: float) -> str:
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"


def main(argv=None):
    d = Path((argv or sys.argv[1:] or ["models"])[0])
    m = tomllib.loads((d / "manifest.toml").read_text())
    nets = m["net"]
    total = sum((d / n["file"]).stat().st_size for n in nets)
    print(f"{len(nets)} nets, {total / 1e6:.2f} MB of int8 (and float GRU) ONNX in {d}/\n")
    print("| net | role | sector | input | MACs | params | data set | training roll deg | validation (float / int8) |")
    print("|---|---|---:|---:|---:|---:|---|---|---|")
    for n in nets:
        mt = n.get("metrics", {})
        keys = sorted({k.split("_", 1)[1] for k in mt if k.startswith("float_")})
        val = ", ".join(f"{k} {fmt(mt['float_' + k])} / {fmt(mt['int8_' + k])}" for k in keys) or ", ".join(f"{k} {fmt(v)}" for k, v in mt.items())
        roll = n.get("roll_deg", [0.0, 360.0])
        print(f"| {n['name']} | {n['role']} | {n['sector']} | {n['input_size']} | {n['macs'] / 1e6:.1f} M | {n['params'] / 1e3:.0f} k | {n['dataset']} | "
              f"{roll[0]:g} .. {roll[1]:g} | {val} |")
    per_role = {}
    for n in nets:
        for k, v in n.get("metrics", {}).items():
            if k.startswith("int8_") or n["quantization"] == "float32":
                per_role.setdefault((n["role"], k), []).append(v)
    print("\n| role | metric | mean over nets | min | max |")
    print("|---|---|---:|---:|---:|")
    for (role, k), vs in sorted(per_role.items()):
        print(f"| {role} | {k} | {fmt(sum(vs) / len(vs))} | {fmt(min(vs))} | {fmt(max(vs))} |")


if __name__ == "__main__":
    main()
