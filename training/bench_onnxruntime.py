"""The bundle's nets in onnxruntime (one thread, CPU) on the same inputs as the tract
bench (`cargo bench --bench estimator`), and tract's latency as a ratio to it.

    cargo bench --bench estimator
    training/py training/bench_onnxruntime.py [--models models] [--criterion target/criterion]
"""

from __future__ import annotations

import argparse
import json
import time
import tomllib
from pathlib import Path

import numpy as np

ROLES = [("shift", None, "Shift"), ("sector", None, "Sector"), ("sector_td_cnn", None, "SectorTdCnn"), ("position", 0, "Position"), ("roll", 0, "Roll")]


def ort_ms(path: Path, size: int, runs: int) -> float:
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    x = (np.arange(size * size) % 251).astype(np.float32).reshape(1, 1, size, size) / 251.0
    name = sess.get_inputs()[0].name
    for _ in range(5):
        sess.run(None, {name: x})
    t = []
    for _ in range(runs):
        t0 = time.perf_counter()
        sess.run(None, {name: x})
        t.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(t))


def tract_ms(criterion: Path, label: str) -> float | None:
    p = criterion / "net" / label / "new" / "estimates.json"
    if not p.exists():
        return None
    return json.loads(p.read_text())["median"]["point_estimate"] / 1e6


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, default=Path("models"))
    ap.add_argument("--criterion", type=Path, default=Path("target/criterion"))
    ap.add_argument("--runs", type=int, default=50)
    a = ap.parse_args(argv)
    nets = tomllib.loads((a.models / "manifest.toml").read_text())["net"]
    print(f"{'net':<22}{'precision':>10}{'onnxruntime ms':>16}{'tract ms':>10}{'tract / ort':>13}")
    for role, sector, label in ROLES:
        n = next((n for n in nets if n["role"] == role and (sector is None or n["sector"] == sector)), None)
        if n is None:
            continue
        for prec, key in (("int8", "file"), ("float", "float_file")):
            f = n.get(key)
            if not f or not (a.models / f).exists():
                continue
            o = ort_ms(a.models / f, n["input_size"], a.runs)
            t = tract_ms(a.criterion, f"{label}_{prec}_{n['input_size']}px")
            ratio = f"{t / o:.2f}" if t else "-"
            print(f"{n['name']:<22}{prec:>10}{o:>16.3f}{(f'{t:.3f}' if t else '-'):>10}{ratio:>13}")


if __name__ == "__main__":
    main()
