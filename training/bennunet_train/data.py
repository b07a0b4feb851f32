"""Data sets written by `bennunet dataset`: labels.csv + PNGs + manifest.json.

Label geometry is never recomputed here: targets come from the labels. Images are
reduced to the net's input size by an integer box filter, the same one the flight side
applies (`GrayImage::resize` in the Rust crate).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from .roles import ROLES

HEADER_FIRST = "file,split,x_m,y_m,z_m"


class DataError(ValueError):
    """A data set that cannot be used; the message names the file."""


def read_manifest(set_dir: Path) -> dict:
    p = Path(set_dir) / "manifest.json"
    if not p.exists():
        raise DataError(f"{set_dir}: no manifest.json; generate it with `bennunet dataset`")
    m = json.loads(p.read_text())
    if m.get("status") != "complete":
        raise DataError(f"{set_dir}: the set is not complete; run `bennunet dataset ... --resume`")
    return m


def read_labels(set_dir: Path) -> list[dict]:
    p = Path(set_dir) / "labels.csv"
    with open(p, newline="") as f:
        text = f.read()
    if not text.startswith(HEADER_FIRST):
        raise DataError(f"{p}: not a bennunet labels file")
    rows = list(csv.DictReader(text.splitlines()))
    return rows


def box_downscale(img: np.ndarray, size: int) -> np.ndarray:
    h, w = img.shape
    if h % size or w % size or h // size != w // size:
        raise DataError(f"image of {w}x{h} cannot be box-filtered to {size}x{size} (integer factor needed)")
    k = h // size
    return img.reshape(size, k, size, k).mean(axis=(1, 3))


NORMALISATIONS = ("unit", "peak")


def peak_level(pixels: np.ndarray) -> int:
    """The 8-bit level at the 99.9th percentile of a frame's pixels (at least 1): the
    rank is ceil(0.999 n) in integer arithmetic, the same as the flight side's
    `estimator::preprocess::peak_level`."""
    flat = np.asarray(pixels, dtype=np.uint8).ravel()
    n = flat.size
    k = (999 * n + 999) // 1000 - 1
    return max(int(np.partition(flat, k)[k]), 1)


def normalise(pixels_u8: np.ndarray, size: int, normalisation: str) -> np.ndarray:
    """8-bit frame -> the net's float32 input at `size`: box filter, then
    `unit`: value = pixel / 255; `peak`: value = min(pixel / peak_level, 1), which takes
    out the exposure (brightness -98 %..+260 %) before the first convolution, so int8
    activations keep their resolution on dark frames."""
    a = box_downscale(np.asarray(pixels_u8, dtype=np.float32) / 255.0, size)
    if normalisation == "peak":
        a = np.minimum(a * (255.0 / peak_level(pixels_u8)), 1.0)
    elif normalisation != "unit":
        raise DataError(f"unknown normalisation '{normalisation}'; known: {NORMALISATIONS}")
    return a.astype(np.float32)


def translate(x: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """Moves the content of (..., H, W) images by (dx, dy) whole pixels, black where
    nothing comes in (the flight de-shift's rule, estimator::preprocess::deshift_into)."""
    h, w = x.shape[-2:]
    out = np.zeros_like(x)
    if abs(dx) < w and abs(dy) < h:
        out[..., max(dy, 0):h + min(dy, 0), max(dx, 0):w + min(dx, 0)] = x[..., max(-dy, 0):h - max(dy, 0), max(-dx, 0):w - max(dx, 0)]
    return out


def dihedral(x: np.ndarray, shift: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """One of the 8 symmetries of the square (k in 0..8) applied to (..., H, W) images and
    to the target's offset from the image centre (dx along columns, dy along rows):
    bit 2 transposes (dx <-> dy), bit 1 flips the rows (dy -> -dy), bit 0 the columns
    (dx -> -dx). Exact for the shift net's labels: the centre maps to itself and a body seen
    mirrored or turned by quarter turns is still a body at the mapped offset."""
    dx, dy = float(shift[0]), float(shift[1])
    if k & 4:
        x, dx, dy = np.swapaxes(x, -1, -2), dy, dx
    if k & 2:
        x, dy = x[..., ::-1, :], -dy
    if k & 1:
        x, dx = x[..., :, ::-1], -dx
    return np.ascontiguousarray(x), np.array([dx, dy], dtype=np.asarray(shift).dtype)


def cut_window(x: np.ndarray, rng: np.random.Generator, max_shift: float, eraser_p: float, max_fraction: float = 0.5) -> np.ndarray:
    """A centred image (..., S, S) as the de-shift (and de-rotation) returns it from a frame
    whose camera pointed (sx, sy) px off (uniform in [-max_shift, max_shift] per axis,
    input px) and, with probability `eraser_p`, that frame's shift eraser (one side, or two
    contiguous sides, each cut by up to `max_fraction` of it; augment::Eraser::random):
    black wherever that frame did not reach. The frame is turned by a uniform random angle
    about the target's centre, as a north-up bundle's de-rotation turns it (for a
    free-roll bundle, whose frames are not turned, a superset of what it sees)."""
    s = x.shape[-1]
    sx, sy = rng.uniform(-max_shift, max_shift, size=2)
    band = [0.0, 0.0, 0.0, 0.0]  # left, top, right, bottom of the frame
    if rng.uniform() < eraser_p:
        side = int(rng.integers(0, 4))
        sides = [side, (side + 1) % 4] if rng.integers(0, 2) else [side]
        for k in sides:
            band[k] = max(1.0, round(rng.uniform(0, max_fraction) * s))
    keep = cut_mask(s, sx, sy, rng.uniform(0, 2 * np.pi), band)
    return np.where(keep, x, 0).astype(x.dtype)


def cut_mask(s: int, sx: float, sy: float, turn: float, band) -> np.ndarray:
    """(S, S) bool: the centred pixels whose frame pixel (the centred offset turned by
    `turn` rad about the centre, plus (sx, sy)) lies in the frame less its eraser bands
    (left, top, right, bottom, px)."""
    c = (np.arange(s) + 0.5) - s / 2.0
    qx, qy = np.meshgrid(c, c)  # offsets from the centre, [row j, column i]
    fx = np.cos(turn) * qx - np.sin(turn) * qy + s / 2.0 + sx
    fy = np.sin(turn) * qx + np.cos(turn) * qy + s / 2.0 + sy
    return (fx >= band[0]) & (fx < s - band[2]) & (fy >= band[1]) & (fy < s - band[3])


def load_image(path: Path, size: int, normalisation: str = "unit") -> np.ndarray:
    """8-bit PNG -> float32 in [0, 1] at `size` (box filter, then the normalisation)."""
    return normalise(np.asarray(Image.open(path).convert("L"), dtype=np.uint8), size, normalisation)


class LabelledImages(torch.utils.data.Dataset):
    """Images of one or more splits with role-specific targets, cached in memory (uint8)."""

    def __init__(self, set_dir: Path, splits: tuple[str, ...], role: str, input_size: int,
                 max_items: int | None = None, scaling: dict | None = None,
                 online_brightness=None, online_noise: float = 0.0, seed: int = 0, normalisation: str = "unit",
                 online_shift_px: float = 0.0, online_dihedral: bool = False,
                 online_cut: float = 0.0, online_cut_px: float = 0.0, online_cut_eraser: float = 0.0):
        # Which roles these augmentations keep exact is NetConfig.validate's to check.
        self.online_dihedral = online_dihedral
        self.dir = Path(set_dir)
        self.normalisation = normalisation
        self.manifest = read_manifest(self.dir)
        rows = [r for r in read_labels(self.dir) if r["split"] in splits]
        if "test" in splits and len(splits) > 1:
            raise DataError("the test split is held out: never mix it with train/val")
        if role not in ROLES:
            raise DataError(f"unknown role '{role}'; known: {tuple(ROLES)}")
        self.role = role
        self.spec = ROLES[role]
        self.size = input_size
        self.seq = self.spec.sequence
        if self.seq:
            groups: dict[int, list[dict]] = {}
            for r in rows:
                groups.setdefault(int(r["sequence_id"]), []).append(r)
            items = [sorted(g, key=lambda r: int(r["frame_index"])) for _, g in sorted(groups.items())]
            if not items or int(items[0][0]["sequence_id"]) < 0:
                raise DataError(f"{self.dir}: sector_td needs a sequence set")
        else:
            items = [[r] for r in rows]
        if max_items:
            items = items[:max_items]
        if not items:
            raise DataError(f"{self.dir}: no rows in splits {splits}")
        self.items = items
        flat = [r for it in items for r in it]
        self.image_size = int(flat[0]["size"])
        self.fov_deg = float(flat[0]["fov_deg"])
        self.images = np.stack([(load_image(self.dir / r["file"], input_size, normalisation) * 255.0 + 0.5).astype(np.uint8) for r in flat])
        self.scaling = scaling or self.default_scaling(flat)
        self.targets = np.stack([self.target(it[-1] if self.seq else it[0]) for it in items]).astype(np.int64 if self.spec.classifier else np.float32)
        self.frames = len(items[0])
        self.online_brightness = online_brightness
        self.online_noise = online_noise
        # in input pixels (the images are cached at the net's input size)
        self.online_shift = int(round(online_shift_px * input_size / self.image_size))
        self.online_cut, self.online_cut_eraser = online_cut, online_cut_eraser
        self.online_cut_px = online_cut_px * input_size / self.image_size
        self.rng = np.random.default_rng(seed)

    def default_scaling(self, rows):
        return self.spec.scaling(rows, self.image_size)

    def target(self, r: dict):
        return self.spec.target(r, self.scaling)

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        if self.seq:
            x = self.images[i * self.frames:(i + 1) * self.frames].astype(np.float32)[:, None] / 255.0
        else:
            x = self.images[i].astype(np.float32)[None] / 255.0
        if self.online_brightness is not None:
            x = np.minimum(x * (1.0 + self.rng.uniform(*self.online_brightness)), 1.0)
        if self.online_cut > 0 and self.rng.uniform() < self.online_cut:
            x = cut_window(x, self.rng, self.online_cut_px, self.online_cut_eraser)
        if self.online_shift > 0:
            x = translate(x, *self.rng.integers(-self.online_shift, self.online_shift + 1, size=2))
        if self.online_noise > 0:
            x = np.clip(x + self.rng.normal(0, self.rng.uniform(0, self.online_noise), x.shape), 0, 1)
        y = np.asarray(self.targets[i])
        if self.online_dihedral:
            x, y = dihedral(x, y, int(self.rng.integers(0, 8)))
        return torch.from_numpy(x.astype(np.float32)), torch.from_numpy(y)
