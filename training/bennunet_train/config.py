"""Network configs (config/training/*.toml)."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

from .roles import ROLES as ROLE_TABLE

ROLES = tuple(ROLE_TABLE)
ARCHS = ("base", "compact")


class ConfigError(ValueError):
    """A bad training config; the message names the file and the key."""


@dataclasses.dataclass
class NetConfig:
    name: str
    role: str
    dataset: str
    arch: str = "compact"
    input_size: int = 112
    epochs: int = 30
    batch_size: int = 32
    lr: float = 0.02
    momentum: float = 0.9
    weight_decay: float = 1e-4
    schedule: str = "cosine"  # cosine | step | constant
    patience: int = 8
    seed: int = 1
    width: int = 16  # channels of the first conv of the compact net
    normalisation: str = "unit"  # unit | peak (data.normalise)
    online_brightness: tuple[float, float] | None = None
    online_noise: float = 0.0
    # Random whole-pixel translation (up to this many source px per axis, black fill) of
    # each training image: the residual of the flight de-shift, which the nets after the
    # shift net see (the shift net errs by ~20-30 px at 224). Label-preserving for every
    # role but the shift net's own.
    online_shift_px: float = 0.0
    # What the de-shift makes of an off-nadir frame: with probability online_cut, the
    # centred training image is seen through the frame of a camera pointed up to
    # online_cut_px source px off per axis (uniform, the data sets' max_shift_px_at_224
    # rule), and, with probability online_cut_eraser, with a shift eraser's bands on one
    # or two contiguous sides of that frame (up to half of it each): black wherever that
    # frame does not reach once de-shifted (data.cut_window). For the nets after the
    # de-shift (sector, position, roll), which otherwise train on whole centred targets.
    online_cut: float = 0.0
    online_cut_px: float = 120.0
    online_cut_eraser: float = 0.0
    # A random one of the 8 quarter-turn/mirror symmetries of each training image, its
    # label mapped with it (data.dihedral): exact for the shift net only, whose labels are
    # pixel offsets; the others' labels (sector, position, roll) do not map so.
    online_dihedral: bool = False
    # Regression loss of the shift and roll nets: "mse", or "l1" (the MAE the shift net
    # is judged by; less pull from the frames whose centre is ambiguous). Position nets
    # use the translation loss, classifiers cross-entropy.
    loss: str = "mse"
    # "sgd" (Nesterov momentum) or "adamw" (lr about 1e-3 to 4e-3): on the per-sector
    # position nets AdamW reached a lower error in the same epochs (position.toml).
    optimizer: str = "sgd"
    # A run (a directory holding best.pt) or a runs directory holding a run of this net's
    # name, whose best weights seed this net (fine-tuning; optimizer and schedule start
    # fresh): a net trained on a small set goes on learning on a larger one without
    # paying again for the epochs it has had. "" : none (a suite item that trains from
    # scratch where its base suite's item fine-tunes).
    init_from: str | None = None
    max_train: int | None = None  # cap on training images (quick runs)
    sector: int | None = None
    num_workers: int = 0

    @staticmethod
    def load(path: Path, **overrides) -> "NetConfig":
        try:
            raw = tomllib.loads(Path(path).read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise ConfigError(f"{path}: {e}") from e
        raw.update({k: v for k, v in overrides.items() if v is not None})
        fields = {f.name for f in dataclasses.fields(NetConfig)}
        unknown = sorted(set(raw) - fields)
        if unknown:
            raise ConfigError(f"{path}: unknown key(s) {unknown}; known: {sorted(fields)}")
        raw.setdefault("name", Path(path).stem)
        if raw.get("init_from") == "":  # a suite item dropping its base suite's source
            raw["init_from"] = None
        if isinstance(raw.get("online_brightness"), list):
            raw["online_brightness"] = tuple(raw["online_brightness"])
        cfg = NetConfig(**raw)
        cfg.validate(path)
        return cfg

    def validate(self, path) -> None:
        def bad(key, msg):
            raise ConfigError(f"{path}: key '{key}': {msg}")

        if self.role not in ROLES:
            bad("role", f"'{self.role}' is not one of {ROLES}")
        if self.arch not in ARCHS:
            bad("arch", f"'{self.arch}' is not one of {ARCHS}")
        if self.input_size < 16 or self.input_size % 16:
            bad("input_size", f"{self.input_size} must be a multiple of 16, at least 16")
        for k in ("epochs", "batch_size", "patience", "width"):
            if getattr(self, k) < 1:
                bad(k, "must be at least 1")
        if not self.lr > 0:
            bad("lr", "must be positive")
        if self.normalisation not in ("unit", "peak"):
            bad("normalisation", f"'{self.normalisation}' is not unit or peak")
        if self.normalisation == "peak" and self.online_brightness is not None:
            bad("online_brightness", "has no effect after the peak normalisation (it removes the exposure); drop one of them")
        if not (0.0 <= self.online_shift_px <= 112.0):
            bad("online_shift_px", f"{self.online_shift_px} is not in [0, 112]")
        if self.role == "shift" and self.online_shift_px > 0:
            bad("online_shift_px", "would change the shift net's own labels; it is for the nets after the de-shift")
        for k in ("online_cut", "online_cut_eraser"):
            if not (0.0 <= getattr(self, k) <= 1.0):
                bad(k, f"{getattr(self, k)} is a probability: it must be in [0, 1]")
        if not (0.0 <= self.online_cut_px <= 224.0):
            bad("online_cut_px", f"{self.online_cut_px} is not in [0, 224]")
        if self.role == "shift" and self.online_cut > 0:
            bad("online_cut", "is for the nets after the de-shift; the shift net sees the off-nadir frames themselves")
        if self.online_dihedral and self.role != "shift":
            bad("online_dihedral", f"keeps only the shift net's labels exact; the {self.role} net's labels do not mirror")
        if self.loss not in ("mse", "l1"):
            bad("loss", f"'{self.loss}' is not mse or l1")
        if self.loss not in ROLE_TABLE[self.role].losses:
            bad("loss", f"applies to the {', '.join(n for n, r in ROLE_TABLE.items() if len(r.losses) > 1)} nets; the {self.role} net's loss is fixed")
        if self.optimizer not in ("sgd", "adamw"):
            bad("optimizer", f"'{self.optimizer}' is not sgd or adamw")
        if self.optimizer == "adamw" and self.lr > 0.01:
            bad("lr", f"{self.lr} looks like an SGD learning rate; AdamW wants about 1e-3 to 4e-3 (set lr with optimizer)")
        if self.schedule not in ("cosine", "step", "constant"):
            bad("schedule", f"'{self.schedule}' is not cosine, step or constant")
        if ROLE_TABLE[self.role].per_sector and self.sector is None and "{sector" not in self.dataset:
            bad("sector", "per-sector nets need a sector (or a dataset name with {sector:02})")

    def dataset_name(self) -> str:
        return self.dataset.format(sector=self.sector if self.sector is not None else 0)
