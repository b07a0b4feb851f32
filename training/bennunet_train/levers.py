"""Lever study of issue "Accuracy": one shared net that sees the frame as the flight side
could prepare it, scored on a data set's held-out test split.

Each arm is one way of preparing the input and one set of heads, on the same compact trunk
(the flown width-8 design at 112 px, so the compute per frame is today's):
- `input = "frame"`: the whole frame box-filtered to 112 px (what the flown nets see);
- `input = "descale"`: a crop around the target centre whose half-side is 1.15 times the
  target's apparent radius (the farthest lit pixel from the centre, after a 2x2 box filter,
  a threshold and a 3x3 erosion that removes isolated noise), resampled to 112 px, so a
  6 km and a 20 km frame look alike; the measured radius is an input of the dense layer and
  the range is predicted as a residual to `K / radius`;
- `sun = true`: the Sun direction in the camera frame (known onboard from the attitude
  system and the ephemeris) is an input of the dense layer;
- heads: 32 sector logits (cross-entropy) beside a direction (unit vector of the position,
  chord loss) and a log-range head, all from one trunk trained on every sector's frames;
  the position is range * direction.

The target centre is the label's (the centred sets' origin) plus a uniform jitter of
`centre_jitter_px` (at 224 px) per axis, which stands for the shift net's error (6.8 px
on centred frames with bundle 7). Every arm resumes from its checkpoint; results go to
`<out>/<arm>/result.json` and a table to `<out>/levers.md`.

    training/py -m bennunet_train experiment config/experiments/e12_levers.toml --root data/experiments
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from torch import nn

from .data import peak_level, read_labels, read_manifest
from .models import CompactCnn, Dense
from .train import seed_everything

SIZE = 112
# Training and scoring run on a CUDA GPU when there is one (training/gpu_suite.sh), else
# on the CPU; the frames stay in host memory and each batch is prepared on the device.
DEVICE = torch.device("cuda" if torch.cuda.is_available() else "cpu")


def quat_to_matrix(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def sector_of(d: np.ndarray) -> np.ndarray:
    """geometry::SectorId::from_lat_lon for unit vectors (N, 3)."""
    lat = np.degrees(np.arcsin(np.clip(d[:, 2], -1, 1)))
    lon = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 360.0
    lat_bin = np.clip(np.floor((lat + 90.0) / 45.0), 0, 3)
    lon_bin = np.clip(np.floor(lon / 45.0), 0, 7)
    return (8 * lat_bin + lon_bin).astype(np.int64)


# The de-scale's range constant K (range = K / apparent radius in px) is stated at this
# field of view, MapCam's (the manifest's `descale.fov_deg`): a frame of another camera
# scales it by its focal length, as `Descale::range_k_for` does on the flight side, so one
# arm trains on and one bundle reads the frames of every camera.
K_FOV_DEG = 3.97


class FrameSet:
    """A split of a data set held at its own size (uint8) with the labels the study needs."""

    def __init__(self, set_dir: Path | list[Path], splits: tuple[str, ...], limit: int | None = None, log=print, flight_shift: Path | None = None):
        # Several data sets (e.g. one per shape model) are read as one: `limit` is shared
        # evenly among them, and every image must have the same size.
        dirs = set_dir if isinstance(set_dir, list) else [set_dir]
        per = None if limit is None else -(-limit // len(dirs))
        rows, owners = [], []
        for d in dirs:
            read_manifest(d)
            rs = [r for r in read_labels(d) if r["split"] in splits][:per]
            if not rs:
                raise ValueError(f"{d}: no rows in splits {splits}")
            rows += rs
            owners += [d] * len(rs)
        t0 = time.time()
        # One array, filled and normalised in place: a list of frames, its stack and a
        # normalised copy would hold three times the set (19 GB for 128,000 frames at 224).
        first = np.asarray(Image.open(owners[0] / rows[0]["file"]).convert("L"), dtype=np.uint8)
        self.size = first.shape[-1]
        self.images = np.empty((len(rows),) + first.shape, dtype=np.uint8)
        self.mask = np.empty((len(rows), self.size // 2, self.size // 2), dtype=bool)
        for b in range(0, len(rows), 512):
            batch = []
            for d, r in zip(owners[b:b + 512], rows[b:b + 512]):
                im = np.asarray(Image.open(d / r["file"]).convert("L"), dtype=np.uint8)
                if im.shape != first.shape:
                    raise ValueError(f"{d / r['file']}: {im.shape[1]} x {im.shape[0]} px, the set's first image "
                                     f"{first.shape[1]} x {first.shape[0]}; make the sets at one size")
                batch.append(peak_normalised(im))
            # Made once: the peak-normalised frame (8-bit) and its lit mask at half size (the
            # two costly steps of preparing an input; the centre-dependent rest runs per batch).
            x = torch.from_numpy(np.stack(batch))[:, None]
            self.images[b:b + 512] = (x[:, 0] * 255.0 + 0.5).to(torch.uint8).numpy()
            self.mask[b:b + 512] = lit_mask(x)[:, 0].numpy()
        log(f"  {'+'.join(d.name for d in dirs)} {'/'.join(splits)}: {len(rows)} images in {time.time() - t0:.0f} s")
        p = np.array([[float(r[k]) for k in ("x_m", "y_m", "z_m")] for r in rows])
        self.range = np.linalg.norm(p, axis=1)
        self.direction = p / self.range[:, None]
        self.sector = np.array([int(r["sector"]) for r in rows], dtype=np.int64)
        self.shift = np.array([[float(r["shift_dx_px"]), float(r["shift_dy_px"])] for r in rows])
        sun_b = np.array([[float(r[k]) for k in ("sun_x", "sun_y", "sun_z")] for r in rows])
        self.sun_cam = np.stack([quat_to_matrix([float(r[k]) for k in ("qw", "qx", "qy", "qz")]).T @ s for r, s in zip(rows, sun_b)])
        self.phase = np.array([float(r["phase_deg"]) for r in rows])
        self.fov_deg = np.array([float(r["fov_deg"]) for r in rows])
        # each frame's focal length over the K camera's (1 exactly for MapCam frames)
        self.k_scale = np.tan(np.radians(K_FOV_DEG) / 2) / np.tan(np.radians(self.fov_deg) / 2)
        # The flight side's shift-net centre of each frame (NaN where it gave none), from
        # `bennunet eval` runs over the sets: <flight_shift>/<set>/<split>/eval.csv.
        self.flight_shift = np.full((len(rows), 2), np.nan)
        if flight_shift is not None:
            got = {}
            for d in dirs:
                for sp in splits:
                    f = flight_shift / d.name / sp / "eval.csv"
                    if not f.exists():
                        raise ValueError(f"{f}: missing; make it with `bennunet eval --models BUNDLE --data {d} --split {sp} --out {f.parent}`")
                    with open(f, newline="") as fh:
                        for e in csv.DictReader(fh):
                            if e["dx_px"] and e["dy_px"]:
                                got[(d.name, e["file"])] = (float(e["dx_px"]), float(e["dy_px"]))
            for k, (d, r) in enumerate(zip(owners, rows)):
                if (d.name, r["file"]) in got:
                    self.flight_shift[k] = got[(d.name, r["file"])]
            log(f"  flight shift-net centres for {np.isfinite(self.flight_shift[:, 0]).sum()} of {len(rows)} frames")

    def __len__(self):
        return len(self.range)


def peak_normalised(img: np.ndarray) -> np.ndarray:
    """An 8-bit frame at its own size as min(pixel / peak, 1), float32, with the flight
    side's peak level (`data.peak_level`, the 99.9th-percentile rule)."""
    x = img.astype(np.float32) / np.float32(255.0)
    return np.minimum(x / (np.float32(peak_level(img)) / np.float32(255.0)), np.float32(1.0))


def lit_mask(x: torch.Tensor, threshold: float = 0.12) -> torch.Tensor:
    """(B, 1, S/2, S/2) bool: lit after a 2x2 box filter and a threshold on the
    peak-normalised frame, then a 3x3 erosion that removes isolated noise."""
    m = (F.avg_pool2d(x, 2) > threshold).float()
    return -F.max_pool2d(-m, 3, stride=1, padding=1) > 0.5


def apparent_radius(mask: torch.Tensor, centre: torch.Tensor, s: int) -> torch.Tensor:
    """The distance (px at the frame's size s) from `centre` (B, 2; x, y) to the farthest
    lit pixel of `mask` (B, S/2, S/2)."""
    c = (torch.arange(s // 2, dtype=torch.float32, device=mask.device) + 0.5) * 2
    dx = c[None, None, :] - centre[:, 0, None, None]
    dy = c[None, :, None] - centre[:, 1, None, None]
    d = torch.sqrt(dx * dx + dy * dy) * mask
    r = d.flatten(1).max(dim=1).values
    return torch.where(r > 4, r, torch.full_like(r, s / 4))


def crop(x: torch.Tensor, centre: torch.Tensor, half: torch.Tensor, out: int = SIZE) -> torch.Tensor:
    """Bilinear resample of the square of half-side `half` around `centre` to out x out
    (zeros outside the frame)."""
    s = x.shape[-1]
    u = (torch.arange(out, dtype=torch.float32, device=x.device) + 0.5) / out * 2 - 1
    gx = (centre[:, 0, None, None] + u[None, None, :] * half[:, None, None]) / s * 2 - 1
    gy = (centre[:, 1, None, None] + u[None, :, None] * half[:, None, None]) / s * 2 - 1
    grid = torch.stack([gx.expand(-1, out, out), gy.expand(-1, out, out)], dim=-1)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


class SharedNet(nn.Module):
    """The compact trunk, its dense layer fed with the flattened features and the aux
    inputs, and the heads: 32 sector logits, a direction (3) and a log range (1)."""

    def __init__(self, width: int, n_aux: int, features: int = 64):
        super().__init__()
        # CompactCnn's convolutions; its own dense layer is built and dropped, so the random
        # stream (and every committed result of experiment 12) stays as it was.
        self.convs = CompactCnn(SIZE, 0, width, features).convs
        s = SIZE // 16
        self.fc1 = Dense(width * s * s + n_aux, features)
        self.head = Dense(features, 32 + 3 + 1)
        self.n_aux = n_aux

    def forward(self, x, aux, sector=None):
        f = torch.flatten(self.convs(x), 1)
        if self.n_aux:
            f = torch.cat([f, aux], dim=1)
        return self.head(F.relu(self.fc1(f)))


class SectorHeadNet(nn.Module):
    """Lever 2 of issue "Accuracy": one trunk, a sector head, and one regression head per
    sector (its own dense layer on the trunk's flattened features and the aux inputs, then
    a direction (3) and a log range (1)), so the flight side keeps dispatching to the
    chosen sector's head as it dispatches to that sector's net today, while the
    convolutions learn from every sector's frames. `forward(x, aux, sector)` returns the
    32 logits beside the outputs of head `sector` (B,) for each frame."""

    def __init__(self, width: int, n_aux: int, features: int = 64):
        super().__init__()
        self.convs = CompactCnn(SIZE, 0, width, features).convs
        s = SIZE // 16
        n_in = width * s * s + n_aux
        self.fc1 = Dense(n_in, features)
        self.head = Dense(features, 32)
        # per-sector heads as stacked weights (gathered per frame), initialised like Dense
        self.w1 = nn.Parameter(torch.randn(32, n_in, features) * math.sqrt(2.0 / n_in))
        self.b1 = nn.Parameter(torch.zeros(32, features))
        self.w2 = nn.Parameter(torch.randn(32, features, 4) * math.sqrt(1.0 / features))
        self.b2 = nn.Parameter(torch.zeros(32, 4))
        self.n_aux = n_aux

    def forward(self, x, aux, sector):
        f, logits = self.trunk(x, aux)
        return torch.cat([logits, self.regress(f, sector)], dim=1)

    def trunk(self, x, aux):
        """The features (with the aux inputs) and the sector logits."""
        f = torch.flatten(self.convs(x), 1)
        if self.n_aux:
            f = torch.cat([f, aux], dim=1)
        return f, self.head(F.relu(self.fc1(f)))

    def regress(self, f, sector):
        """Head `sector` (B,) of each frame on its features: direction (3), log range (1)."""
        h = F.relu(torch.bmm(f[:, None, :], self.w1[sector])[:, 0] + self.b1[sector])
        return torch.bmm(h[:, None, :], self.w2[sector])[:, 0] + self.b2[sector]


# The widest crop blur a bundle may carry (px of the crop): the flight side refuses a
# manifest beyond `bundle::MAX_BLUR_SIGMA_PX`, so an arm may not train on one.
MAX_CROP_BLUR_PX = 4.0


def gaussian_taps(sigma: float) -> np.ndarray:
    """The crop blur's taps (float32): exp(-k^2 / (2 sigma^2)) for k in -R..R, R =
    ceil(3 sigma), normalised to sum 1 in float64; the flight side's
    `descale::gaussian_taps` is the same rule."""
    r = math.ceil(3.0 * sigma)
    k = np.arange(-r, r + 1, dtype=np.float64)
    w = np.exp(-k * k / (2.0 * sigma * sigma))
    return (w / w.sum()).astype(np.float32)


def blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """The separable Gaussian of `gaussian_taps(sigma)` over (B, 1, H, W), rows then
    columns, zeros beyond the edges (as the flight side's `Descaler::blur_crop`)."""
    w = torch.from_numpy(gaussian_taps(sigma)).to(x.device)
    r = len(w) // 2
    x = F.conv2d(x, w.view(1, 1, 1, -1), padding=(0, r))
    return F.conv2d(x, w.view(1, 1, -1, 1), padding=(r, 0))


def overlap_sector(direction: np.ndarray, margin_deg: float, rng: np.random.Generator | None) -> np.ndarray:
    """The head a training frame teaches: the sector of its direction moved by up to
    `margin_deg` in latitude and (great-circle) longitude, so each sector's head also
    learns the frames just beyond its borders and a classifier that picks the neighbour
    of a border frame still gets a head that knows it (lever 3's overlapping sectors)."""
    if margin_deg <= 0 or rng is None:
        return sector_of(direction)
    lat = np.degrees(np.arcsin(np.clip(direction[:, 2], -1, 1)))
    lon = np.degrees(np.arctan2(direction[:, 1], direction[:, 0]))
    dlat = rng.uniform(-margin_deg, margin_deg, len(lat))
    dlon = rng.uniform(-margin_deg, margin_deg, len(lat)) / np.maximum(np.cos(np.radians(lat)), 0.2)
    la, lo = np.radians(np.clip(lat + dlat, -89.9, 89.9)), np.radians(lon + dlon)
    return sector_of(np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], axis=1))


class Arm:
    KEYS = {"label", "slug", "input", "sun", "width", "epochs", "lr", "batch_size", "centre_jitter_px", "seed", "w_dir", "w_range", "w_sector",
            "online_noise", "heads", "sector_overlap_deg", "init", "centre", "crop_blur_px", "freeze_bn"}

    def __init__(self, cfg: dict, defaults: dict):
        c = {**defaults, **cfg}
        unknown = sorted(set(c) - Arm.KEYS)
        if unknown:
            raise ValueError(f"lever '{c.get('label', '?')}': unknown key(s) {unknown}; known: {sorted(Arm.KEYS)}")
        self.label = c["label"]
        self.slug = c.get("slug") or "".join(ch if ch.isalnum() else "_" for ch in self.label.lower()).strip("_")
        self.input = c.get("input", "frame")
        if self.input not in ("frame", "descale"):
            raise ValueError(f"arm '{self.label}': input must be 'frame' or 'descale', not '{self.input}'")
        self.sun = bool(c.get("sun", False))
        self.width = int(c.get("width", 8))
        self.epochs = int(c.get("epochs", 30))
        self.lr = float(c.get("lr", 2e-3))
        self.batch = int(c.get("batch_size", 64))
        self.jitter = float(c.get("centre_jitter_px", 8.0))
        self.seed = int(c.get("seed", 1))
        self.w_dir = float(c.get("w_dir", 4.0))
        self.w_range = float(c.get("w_range", 4.0))
        self.w_sector = float(c.get("w_sector", 1.0))
        self.noise = float(c.get("online_noise", 0.02))
        self.heads = c.get("heads", "shared")
        if self.heads not in ("shared", "sector"):
            raise ValueError(f"arm '{self.label}': heads must be 'shared' or 'sector', not '{self.heads}'")
        self.overlap = float(c.get("sector_overlap_deg", 0.0))
        # `init = "EXPERIMENT/ARM"`: start from that finished arm's best weights and keep
        # its range constant K (a fine-tune on other frames), relative to the root.
        self.init = c.get("init")
        # centre = "labels": the label's centre + jitter; "flight": the flight side's
        # shift-net centre (+ jitter), so the heads learn the shift net's errors as they
        # fly (its pull toward the lit limb, known from the Sun input), not a zero-mean box.
        self.centre = c.get("centre", "labels")
        if self.centre not in ("labels", "flight"):
            raise ValueError(f"arm '{self.label}': centre must be 'labels' or 'flight', not '{self.centre}'")
        # crop_blur_px: the Gaussian (sigma, px of the crop) over the de-scaled crop, here
        # and in flight (the manifest's `descale.blur_sigma_px`): the nets learn the body's
        # shape and large features, not the facets' fine shading, which differs between
        # shape models (docs/models.md "The blurred crop").
        self.blur = float(c.get("crop_blur_px", 0.0))
        if not 0.0 <= self.blur <= MAX_CROP_BLUR_PX:
            raise ValueError(f"arm '{self.label}': crop_blur_px must be in [0, {MAX_CROP_BLUR_PX:g}], not {self.blur}")
        if self.blur and self.input != "descale":
            raise ValueError(f"arm '{self.label}': crop_blur_px needs input = 'descale'")
        # freeze_bn: batch norms in eval mode while training (an arm that starts from a
        # recovered bundle, `recover-trunk`, whose norms are the folded identity).
        self.freeze_bn = bool(c.get("freeze_bn", False))
        if self.overlap and self.heads != "sector":
            raise ValueError(f"arm '{self.label}': sector_overlap_deg needs heads = 'sector'")

    def model(self) -> nn.Module:
        return (SectorHeadNet if self.heads == "sector" else SharedNet)(self.width, self.n_aux())

    def n_aux(self):
        return (1 if self.input == "descale" else 0) + (3 if self.sun else 0)

    def prepare(self, fs: FrameSet, idx: np.ndarray, k_range: float, rng: np.random.Generator | None, noise: bool):
        """Net inputs of frames idx: (x, aux, log-range base)."""
        s = fs.size
        x = torch.from_numpy(fs.images[idx].astype(np.float32) / 255.0)[:, None].to(DEVICE)
        if noise and self.noise > 0 and rng is not None:
            sig = torch.from_numpy(rng.uniform(0, self.noise, size=(len(idx), 1, 1, 1)).astype(np.float32)).to(DEVICE)
            x = (x + torch.randn_like(x) * sig).clamp(0, 1)
        j = rng.uniform(-self.jitter, self.jitter, size=(len(idx), 2)) if rng is not None else np.zeros((len(idx), 2))
        # The test split gets a fixed jitter of the same size (seeded), not none.
        shift = fs.shift[idx]
        if self.centre == "flight":
            fl = fs.flight_shift[idx]
            shift = np.where(np.isfinite(fl), fl, shift)
        centre = torch.from_numpy((s / 2 + shift + j).astype(np.float32)).to(DEVICE)
        aux = []
        if self.input == "descale":
            r = apparent_radius(torch.from_numpy(fs.mask[idx]).to(DEVICE), centre, s)
            x = crop(x, centre, 1.15 * r)
            if self.blur > 0:
                x = blur(x, self.blur)
            aux.append(torch.log(r / 64.0)[:, None])
            base = torch.log(torch.from_numpy((k_range * fs.k_scale[idx]).astype(np.float32)).to(DEVICE) / r)
        else:
            # the flown nets' input: the frame moved by the centre's error, box-filtered
            dx, dy = (centre - s / 2).round().long().T
            x = torch.stack([torch.roll(x[i], shifts=(int(-dy[i]), int(-dx[i])), dims=(1, 2)) for i in range(len(idx))])
            x = F.avg_pool2d(x, s // SIZE)
            base = torch.full((len(idx),), math.log(10000.0), device=DEVICE)
        if self.sun:
            aux.append(torch.from_numpy(fs.sun_cam[idx].astype(np.float32)).to(DEVICE))
        aux = torch.cat(aux, dim=1) if aux else torch.zeros(len(idx), 0, device=DEVICE)
        return x, aux, base


def losses(out, base, fs: FrameSet, idx, arm: Arm):
    sector = torch.from_numpy(fs.sector[idx]).to(out.device)
    d = torch.from_numpy(fs.direction[idx].astype(np.float32)).to(out.device)
    logr = torch.from_numpy(np.log(fs.range[idx]).astype(np.float32)).to(out.device)
    dh = F.normalize(out[:, 32:35], dim=1)
    lr_hat = base + out[:, 35]
    l_sec = F.cross_entropy(out[:, :32], sector)
    l_dir = torch.linalg.vector_norm(dh - d, dim=1).mean()
    l_rng = (lr_hat - logr).abs().mean()
    return arm.w_sector * l_sec + arm.w_dir * l_dir + arm.w_range * l_rng, dh, lr_hat


def evaluate(model, arm: Arm, fs: FrameSet, k_range: float, seed: int = 12345) -> dict:
    model.eval()
    rng = np.random.default_rng(seed)
    errs, top1, top1_dir, ang, rng_err, oracle = [], [], [], [], [], []
    with torch.no_grad():
        for b in range(0, len(fs), 256):
            idx = np.arange(b, min(b + 256, len(fs)))
            x, aux, base = arm.prepare(fs, idx, k_range, rng, noise=False)
            if arm.heads == "sector":
                # one trunk pass; the true sector's head (the regressors alone), then the
                # classifier's choice (what flies)
                f, logits = model.trunk(x, aux)
                _, dh_t, lr_t = losses(torch.cat([logits, model.regress(f, torch.from_numpy(fs.sector[idx]).to(DEVICE))], dim=1), base, fs, idx, arm)
                p_t = dh_t.cpu().numpy() * np.exp(lr_t.cpu().numpy())[:, None]
                oracle.append(np.linalg.norm(p_t - fs.direction[idx] * fs.range[idx, None], axis=1) / fs.range[idx] * 100)
                out = torch.cat([logits, model.regress(f, logits.argmax(1))], dim=1)
            else:
                out = model(x, aux)
            _, dh, lr_hat = losses(out, base, fs, idx, arm)
            out, dh, lr_hat = out.cpu(), dh.cpu(), lr_hat.cpu()
            p_hat = dh.numpy() * np.exp(lr_hat.numpy())[:, None]
            p = fs.direction[idx] * fs.range[idx, None]
            errs.append(np.linalg.norm(p_hat - p, axis=1) / fs.range[idx] * 100)
            top1.append(out[:, :32].argmax(1).numpy() == fs.sector[idx])
            top1_dir.append(sector_of(dh.numpy()) == fs.sector[idx])
            ang.append(np.degrees(np.arccos(np.clip((dh.numpy() * fs.direction[idx]).sum(1), -1, 1))))
            rng_err.append(np.abs(np.exp(lr_hat.numpy()) / fs.range[idx] - 1) * 100)
    e = np.concatenate(errs)
    return {"frames": int(len(e)), "position_median_pct": float(np.median(e)), "position_p95_pct": float(np.percentile(e, 95)),
            "sector_top1": float(np.concatenate(top1).mean()), "sector_top1_from_direction": float(np.concatenate(top1_dir).mean()),
            "direction_median_deg": float(np.median(np.concatenate(ang))), "range_median_pct": float(np.median(np.concatenate(rng_err))),
            "errors_pct": e.tolist(), "phase_deg": fs.phase.tolist(), "range_m": fs.range.tolist(),
            **({"position_median_pct_true_sector": float(np.median(np.concatenate(oracle)))} if oracle else {})}


def fit_k(arm: Arm, fs: FrameSet) -> float:
    """K of range = K / apparent radius (at K_FOV_DEG's focal length), the median over the
    training frames."""
    if arm.input != "descale":
        return 1.0
    n = min(len(fs), 4000)
    centre = torch.from_numpy((fs.size / 2 + fs.shift[:n]).astype(np.float32))
    r = apparent_radius(torch.from_numpy(fs.mask[:n]), centre, fs.size).numpy()
    return float(np.median(fs.range[:n] * r / fs.k_scale[:n]))


def train_arm(arm: Arm, train: FrameSet, val: FrameSet, test: FrameSet, out: Path, log=print) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    done = out / "result.json"
    if done.exists():
        return json.loads(done.read_text())
    seed_everything(arm.seed)
    model = arm.model().to(DEVICE)
    if arm.init:
        src = out.parent.parent / arm.init
        for f in ("best.pt", "result.json"):
            if not (src / f).exists():
                raise ValueError(f"arm '{arm.slug}': init = '{arm.init}' has no {src / f}; train that arm first")
        model.load_state_dict(torch.load(src / "best.pt", map_location=DEVICE))
        init_res = json.loads((src / "result.json").read_text())
        k_range = float(init_res["k_range"])
        log(f"  {arm.slug}: starts from {src} (K = {k_range:.0f} m px)")
        if abs(float(init_res.get("crop_blur_px", 0.0)) - arm.blur) > 1e-9:
            log(f"  warning: {arm.slug} trains on a crop blur of {arm.blur} px, {src} was trained on {init_res.get('crop_blur_px', 0.0)} px")
    else:
        k_range = fit_k(arm, train)
    opt = torch.optim.AdamW(model.parameters(), lr=arm.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, arm.epochs)
    rng = np.random.default_rng(arm.seed)
    start, best, curves = 0, math.inf, []
    ck = out / "checkpoint.pt"
    if ck.exists():
        st = torch.load(ck, weights_only=False, map_location="cpu")
        model.load_state_dict(st["model"]); opt.load_state_dict(st["opt"]); sched.load_state_dict(st["sched"])
        rng.bit_generator.state = st["rng"]; torch.set_rng_state(st["torch_rng"])
        start, best, curves = st["epoch"], st["best"], st["curves"]
        log(f"  {arm.slug}: resumed at epoch {start}")
    for ep in range(start, arm.epochs):
        model.train()
        if arm.freeze_bn:
            for m in model.modules():
                if isinstance(m, nn.BatchNorm2d):
                    m.eval()
        t0, tot, n = time.time(), 0.0, 0
        perm = rng.permutation(len(train))
        for b in range(0, len(perm) - arm.batch + 1, arm.batch):
            idx = perm[b:b + arm.batch]
            x, aux, base = arm.prepare(train, idx, k_range, rng, noise=True)
            head = torch.from_numpy(overlap_sector(train.direction[idx], arm.overlap, rng)).to(DEVICE) if arm.heads == "sector" else None
            loss, _, _ = losses(model(x, aux, head), base, train, idx, arm)
            opt.zero_grad(); loss.backward(); opt.step()
            tot += loss.item() * len(idx); n += len(idx)
        sched.step()
        v = evaluate(model, arm, val, k_range)
        curves.append({"epoch": ep + 1, "train_loss": tot / n, "val_median_pct": v["position_median_pct"], "val_top1": v["sector_top1"]})
        if v["position_median_pct"] < best:
            best = v["position_median_pct"]
            torch.save(model.state_dict(), out / "best.pt")
        torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(), "rng": rng.bit_generator.state,
                    "torch_rng": torch.get_rng_state(), "epoch": ep + 1, "best": best, "curves": curves}, ck)
        log(f"  {arm.slug} epoch {ep + 1}/{arm.epochs}: loss {tot / n:.4f}, val median {v['position_median_pct']:.2f} % of range, "
            f"top-1 {v['sector_top1']:.3f}, direction {v['direction_median_deg']:.2f} deg, range {v['range_median_pct']:.2f} % ({time.time() - t0:.0f} s)")
    model.load_state_dict(torch.load(out / "best.pt", map_location=DEVICE))
    res = {"label": arm.label, "k_range": k_range, "crop_blur_px": arm.blur, "curves": curves, "test": evaluate(model, arm, test, k_range)}
    done.write_text(json.dumps(res))
    return res


def arm_rows(results: list[dict]) -> list[str]:
    """The arms' test figures as a Markdown table (levers.md and docs/results.md)."""
    lines = ["| arm | sector top-1 (logits) | top-1 of the direction's sector | direction error median deg | range error median % | position median % of range | p95 % | "
             "median % with the true sector's head |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        t = r["test"]
        oracle = t.get("position_median_pct_true_sector")
        lines.append(f"| {r['label']} | {t['sector_top1']:.3f} | {t['sector_top1_from_direction']:.3f} | {t['direction_median_deg']:.2f} | "
                     f"{t['range_median_pct']:.2f} | {t['position_median_pct']:.2f} | {t['position_p95_pct']:.1f} | {'-' if oracle is None else f'{oracle:.2f}'} |")
    return lines


def table(exp: dict, results: list[dict]) -> str:
    n = results[0]["test"]["frames"] if results else 0
    sets = dataset_names(exp)
    return "\n".join([f"# {exp.get('title', exp['name'])}", "", f"Data: {', '.join(f'`{d}`' for d in sets)}, held-out test split ({n} frames); position error in % of range.", "",
                      *arm_rows(results)]) + "\n"


def dataset_names(exp: dict) -> list[str]:
    """An experiment's `dataset`: one name (or path) or a list of them."""
    return exp["dataset"] if isinstance(exp["dataset"], list) else [exp["dataset"]]


def flight_shift_dir(exp: dict) -> Path | None:
    """Where `bennunet eval` wrote the flight side's shift-net centres (`flight_shift`)."""
    return Path(exp["flight_shift"]) if exp.get("flight_shift") else None


def set_dirs(exp: dict, root: Path) -> list[Path]:
    """The experiment's data set(s), names relative to `<root>/datasets`."""
    names = dataset_names(exp)
    dirs = [Path(n) if Path(n).is_absolute() else root / "datasets" / n for n in names]
    for d in dirs:
        if not (d / "manifest.json").exists():
            raise ValueError(f"{d}: no data set; make it with the command in {exp.get('path', 'the config')}'s comment")
    return dirs


def run_levers(exp: dict, root: Path, log=print, only: list[str] | None = None) -> dict:
    """Every lever of an experiment config (`kind = "levers"`), or those in `only`, each
    resumed from its checkpoint; writes `<root>/<name>/results.json` ({slug: result}) and
    levers.md."""
    set_dir = set_dirs(exp, root)
    out = root / exp["name"]
    out.mkdir(parents=True, exist_ok=True)
    log(f"levers {exp['name']}: data {', '.join(map(str, set_dir))}")
    fl = flight_shift_dir(exp)
    train = FrameSet(set_dir, ("train",), exp.get("train_limit"), log, fl)
    val = FrameSet(set_dir, ("val",), exp.get("val_limit", 1000), log, fl)
    test = FrameSet(set_dir, ("test",), exp.get("test_limit"), log, fl)
    arms = [Arm(c, exp.get("defaults", {})) for c in exp["lever"]]
    if only:
        unknown = sorted(set(only) - {a.slug for a in arms})
        if unknown:
            raise ValueError(f"{exp.get('path', exp['name'])}: no arm(s) {unknown}; known: {[a.slug for a in arms]}")
        arms = [a for a in arms if a.slug in only]
    # The other arms' finished results stay in results.json (a run of some arms only).
    done = out / "results.json"
    results = json.loads(done.read_text()) if only and done.exists() else {}
    for arm in arms:
        log(f"lever '{arm.label}' ({arm.slug})")
        r = train_arm(arm, train, val, test, out / arm.slug, log)
        results[arm.slug] = r
        t = r["test"]
        log(f"lever '{arm.label}': test median {t['position_median_pct']:.2f} % of range, p95 {t['position_p95_pct']:.1f}, top-1 {t['sector_top1']:.3f}")
        (out / "levers.md").write_text(table(exp, list(results.values())))
        (out / "results.json").write_text(json.dumps(results))
    return results


def main(argv=None):
    ap = argparse.ArgumentParser(prog="bennunet_train levers", description=__doc__.split("\n\n")[0])
    ap.add_argument("config", type=Path)
    ap.add_argument("--root", type=Path, default=Path("data/experiments"))
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--only", action="append", default=[], metavar="SLUG", help="run only this arm (repeatable)")
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    exp = tomllib.loads(a.config.read_text())
    exp["path"] = str(a.config)
    out = a.root / exp["name"]
    out.mkdir(parents=True, exist_ok=True)
    log_file = open(out / "log.txt", "a")

    def log(msg):
        line = f"{time.strftime('%H:%M:%S')} {msg}"
        print(line, flush=True)
        log_file.write(line + "\n")
        log_file.flush()

    log(f"device {DEVICE}")
    results = run_levers(exp, a.root, log, a.only)
    print(table(exp, list(results.values())))


if __name__ == "__main__":
    main(sys.argv[1:])
