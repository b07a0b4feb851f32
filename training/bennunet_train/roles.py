"""The table of net roles: one row per role says what its net outputs, whether there is
one per sector, its targets and their scaling, its loss, its metrics and its test scores.
Training, data loading, configs, experiments and export read the row, so a new role is
one row here (and its stage on the flight side, `Role` in src/bundle.rs), not edits
across the package."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch import nn

SECTORS = 32


def translation_loss(pred, target):
    """E_T = mean |y - y'| over the position vectors (the paper's eq. 5)."""
    return torch.linalg.vector_norm(pred - target, dim=1).mean()


def position_scaling(rows: list[dict]) -> tuple[list[float], float]:
    """Per-axis offset and one isotropic scale (so the translation loss stays a Euclidean norm)."""
    p = np.array([[float(r["x_m"]), float(r["y_m"]), float(r["z_m"])] for r in rows])
    off = p.mean(axis=0)
    scale = float(np.sqrt(((p - off) ** 2).sum(axis=1).mean())) or 1.0
    return off.tolist(), scale


def _shift_scaling(rows, image_size):
    return {"output_scale": [image_size / 2.0, image_size / 2.0], "output_offset": [0.0, 0.0]}


def _position_scaling(rows, image_size):
    off, scale = position_scaling(rows)
    return {"output_scale": [scale] * 3, "output_offset": off}


def _no_scaling(rows, image_size):
    return {"output_scale": [], "output_offset": []}


def _shift_target(r, scaling):
    s = scaling["output_scale"]
    return np.array([float(r["shift_dx_px"]) / s[0], float(r["shift_dy_px"]) / s[1]])


def _sector_target(r, scaling):
    return np.int64(int(r["sector"]))


def _position_target(r, scaling):
    off, s = scaling["output_offset"], scaling["output_scale"]
    return np.array([(float(r[k]) - off[i]) / s[i] for i, k in enumerate(("x_m", "y_m", "z_m"))])


def _roll_target(r, scaling):
    a = math.radians(float(r["roll_deg"]))
    return np.array([math.sin(a), math.cos(a)])


def _shift_errors(pred, target, ds):
    """Mean of |dx|, |dy| in px."""
    return ((pred - target) * torch.tensor(ds.scaling["output_scale"])).abs().mean(dim=1)


def _position_errors(pred, target, ds):
    return torch.linalg.vector_norm((pred - target) * torch.tensor(ds.scaling["output_scale"]), dim=1)


def _roll_errors(pred, target, ds):
    """The circular difference of the atan2 angles, deg."""
    a = torch.atan2(pred[:, 0], pred[:, 1])
    b = torch.atan2(target[:, 0], target[:, 1])
    return torch.rad2deg(torch.remainder(a - b + math.pi, 2 * math.pi) - math.pi).abs()


def _shift_metrics(e, ds):
    f_px = ds.image_size / 2 / math.tan(math.radians(ds.fov_deg) / 2)
    return {"mae_px": e.mean().item(), "mae_deg": math.degrees(math.atan(e.mean().item() / f_px))}


def _position_metrics(e, ds):
    return {"median_m": e.median().item(), "mean_m": e.mean().item()}


def _roll_metrics(e, ds):
    return {"median_deg": e.median().item(), "mean_deg": e.mean().item()}


def _shift_scores(e, rows):
    return {"p95_px": float(np.percentile(e.numpy(), 95))}


def _position_scores(e, rows):
    e = e.numpy()
    rng = np.array([float(r["range_m"]) for r in rows])
    return {"p95_m": float(np.percentile(e, 95)), "median_pct": float(np.median(100 * e / rng)), "p95_pct": float(np.percentile(100 * e / rng, 95))}


def _roll_scores(e, rows):
    return {"p95_deg": float(np.percentile(e.numpy(), 95))}


@dataclass(frozen=True)
class Role:
    name: str
    #: outputs of the net (its first output tensor)
    outputs: int
    #: one net per sector (its data set is a regional set)
    per_sector: bool = False
    #: integer class targets, cross-entropy, top-1 (else float targets, a regression)
    classifier: bool = False
    #: a time-distributed net over a sequence set's windows
    sequence: bool = False
    #: the `loss` config keys it takes ("mse" first: the default); a fixed loss: ("mse",)
    losses: tuple = ("mse",)
    #: the loss when it is fixed (classifiers: cross-entropy; position: the translation loss)
    fixed_loss: Callable | None = None
    target: Callable | None = None
    scaling: Callable = _no_scaling
    #: each item's error in human units (None for classifiers)
    errors: Callable | None = None
    #: human-unit metrics from the item errors
    metrics: Callable | None = None
    #: extra held-out test scores from the item errors and the label rows
    scores: Callable | None = None

    def loss_fn(self, kind: str = "mse"):
        if self.classifier:
            return nn.CrossEntropyLoss()
        if self.fixed_loss is not None:
            return self.fixed_loss
        return nn.L1Loss() if kind == "l1" else nn.MSELoss()


ROLES: dict[str, Role] = {
    r.name: r
    for r in (
        Role("shift", 2, losses=("mse", "l1"), target=_shift_target, scaling=_shift_scaling, errors=_shift_errors, metrics=_shift_metrics, scores=_shift_scores),
        Role("sector", SECTORS, classifier=True, target=_sector_target),
        Role("sector_td", SECTORS, classifier=True, sequence=True, target=_sector_target),
        Role("position", 3, per_sector=True, fixed_loss=translation_loss, target=_position_target, scaling=_position_scaling, errors=_position_errors,
             metrics=_position_metrics, scores=_position_scores),
        Role("roll", 2, per_sector=True, losses=("mse", "l1"), target=_roll_target, errors=_roll_errors, metrics=_roll_metrics, scores=_roll_scores),
    )
}


def role(name: str) -> Role:
    try:
        return ROLES[name]
    except KeyError:
        raise ValueError(f"unknown role '{name}'; known: {tuple(ROLES)}") from None
