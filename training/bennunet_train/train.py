"""Training of one network: SGD with momentum, a learning-rate schedule, early stopping on
the validation loss, a checkpoint every epoch (resumed automatically), loss and metric
curves as CSV and PNG, deterministic seeds. Runs unchanged on a CUDA device."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from . import roles
from .config import NetConfig
from .data import LabelledImages
from .models import build, count_macs


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)


def loss_fn(role: str, kind: str = "mse"):
    """The loss of a role's row (`roles.ROLES`): cross-entropy, the translation loss, or
    MSE / L1 as configured."""
    return roles.role(role).loss_fn(kind)


def item_errors(role: str, pred: torch.Tensor, target: torch.Tensor, ds: LabelledImages) -> torch.Tensor | None:
    """Each item's error in human units (shift px, position m, roll deg); None for
    classifiers."""
    r = roles.role(role)
    return r.errors(pred, target, ds) if r.errors else None


def metrics(role: str, pred: torch.Tensor, target: torch.Tensor, ds: LabelledImages) -> dict:
    """Human-unit metrics of one pass."""
    r = roles.role(role)
    if r.classifier:
        return {"top1": (pred.argmax(1) == target).float().mean().item()}
    return r.metrics(r.errors(pred, target, ds), ds) if r.metrics else {}


def run_epoch(model, loader, loss, opt, device):
    train = opt is not None
    model.train(train)
    total, n, preds, targets = 0.0, 0, [], []
    with torch.set_grad_enabled(train):
        for x, y in loader:
            x, y = x.to(device), y.to(device)
            out = model(x)
            l = loss(out, y)
            if train:
                opt.zero_grad()
                l.backward()
                opt.step()
            total += l.item() * len(x)
            n += len(x)
            preds.append(out.detach().cpu())
            targets.append(y.detach().cpu())
    return total / max(n, 1), torch.cat(preds), torch.cat(targets)


def plot_curves(csv_path: Path, png_path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(open(csv_path)))
    if not rows:
        return
    ep = [int(r["epoch"]) for r in rows]
    metric_keys = [k for k in rows[0] if k.startswith("val_") and k != "val_loss"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    axes[0].plot(ep, [float(r["train_loss"]) for r in rows], "--", label="train")
    axes[0].plot(ep, [float(r["val_loss"]) for r in rows], label="validation")
    axes[0].set_xlabel("epoch"), axes[0].set_ylabel("loss"), axes[0].legend(), axes[0].set_title(title)
    for k in metric_keys:
        axes[1].plot(ep, [float(r[k]) for r in rows], label=k[4:])
        tk = "train_" + k[4:]
        if tk in rows[0]:
            axes[1].plot(ep, [float(r[tk]) for r in rows], "--", label=tk)
    axes[1].set_xlabel("epoch"), axes[1].legend(), axes[1].set_title("metrics")
    fig.tight_layout()
    fig.savefig(png_path, dpi=80)
    plt.close(fig)


def saved_config(saved: dict) -> dict:
    """A checkpoint's config with the keys added to NetConfig since it was written set to
    their defaults (what that run used): a new option does not orphan older runs."""
    defaults = {f.name: f.default for f in dataclasses.fields(NetConfig) if f.default is not dataclasses.MISSING}
    return {**{k: v for k, v in defaults.items() if k not in saved}, **saved}


def init_path(cfg: NetConfig) -> Path:
    """init_from names a run (holding best.pt) or a runs directory holding a run of this
    net's name."""
    run = Path(cfg.init_from)
    return run / "best.pt" if (run / "best.pt").exists() else run / cfg.name / "best.pt"


def init_weights(model: nn.Module, path: Path, device) -> None:
    """Loads a finished run's best weights into a fresh net of the same shape (init_from)."""
    if not path.exists():
        raise SystemExit(f"{path}: no such run to start from (init_from); train that run first or drop init_from")
    state = torch.load(path, map_location=device, weights_only=False)["model"]
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise SystemExit(f"{path}: its net does not fit this config's (arch, width, input_size, role): {e}") from e


def train(cfg: NetConfig, data_root: Path, out_root: Path, device: str | None = None, log=print) -> dict:
    """Trains (or resumes) one net into out_root/<name>/; returns its summary."""
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    out = Path(out_root) / cfg.name
    out.mkdir(parents=True, exist_ok=True)
    seed_everything(cfg.seed)
    set_dir = Path(data_root) / cfg.dataset_name()
    train_ds = LabelledImages(set_dir, ("train",), cfg.role, cfg.input_size, cfg.max_train,
                              online_brightness=cfg.online_brightness, online_noise=cfg.online_noise, seed=cfg.seed,
                              normalisation=cfg.normalisation, online_shift_px=cfg.online_shift_px,
                              online_dihedral=cfg.online_dihedral, online_cut=cfg.online_cut, online_cut_px=cfg.online_cut_px,
                              online_cut_eraser=cfg.online_cut_eraser)
    val_ds = LabelledImages(set_dir, ("val",), cfg.role, cfg.input_size, scaling=train_ds.scaling, normalisation=cfg.normalisation)
    g = torch.Generator().manual_seed(cfg.seed)
    train_dl = torch.utils.data.DataLoader(train_ds, batch_size=cfg.batch_size, shuffle=True, generator=g, num_workers=cfg.num_workers)
    val_dl = torch.utils.data.DataLoader(val_ds, batch_size=128)
    model = build(cfg.role, cfg.arch, cfg.input_size, cfg.width).to(device)
    ckpt_path, best_path = out / "checkpoint.pt", out / "best.pt"
    if cfg.init_from is not None and not ckpt_path.exists():  # a resumed run has its own weights
        init_weights(model, init_path(cfg), device)
    if cfg.optimizer == "adamw":
        opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    else:
        opt = torch.optim.SGD(model.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay, nesterov=True)
    if cfg.schedule == "cosine":
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs)
    elif cfg.schedule == "step":
        sched = torch.optim.lr_scheduler.StepLR(opt, step_size=max(cfg.epochs // 3, 1), gamma=0.2)
    else:
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda e: 1.0)
    loss = loss_fn(cfg.role, cfg.loss)
    curves = out / "curves.csv"
    start, best, since_best = 0, float("inf"), 0
    if ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location=device, weights_only=False)
        if saved_config(ck["config"]) != cfg.__dict__:
            raise SystemExit(f"{ckpt_path}: checkpoint was made with another config; remove {out} to start over")
        model.load_state_dict(ck["model"]), opt.load_state_dict(ck["opt"]), sched.load_state_dict(ck["sched"])
        torch.set_rng_state(ck["rng"]), g.set_state(ck["gen"])
        train_ds.rng.bit_generator.state = ck["np_rng"]
        start, best, since_best = ck["epoch"] + 1, ck["best"], ck["since_best"]
        log(f"{cfg.name}: resuming after epoch {ck['epoch'] + 1}")
    in_shape = (train_ds.frames, 1, cfg.input_size, cfg.input_size) if roles.role(cfg.role).sequence else (1, cfg.input_size, cfg.input_size)
    macs, params = count_macs(build(cfg.role, cfg.arch, cfg.input_size, cfg.width), in_shape)
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        tqdm = None
    epochs = range(start, cfg.epochs)
    bar = tqdm(epochs, desc=cfg.name, unit="epoch", file=sys.stderr, disable=not sys.stderr.isatty()) if tqdm else epochs
    for epoch in bar:
        if (out / "STOP").exists():
            log(f"{cfg.name}: stopped before epoch {epoch + 1} by {out / 'STOP'} (the best epoch so far is kept)")
            break
        if since_best >= cfg.patience:
            log(f"{cfg.name}: early stop at epoch {epoch} (no validation improvement in {cfg.patience} epochs)")
            break
        t0 = time.time()
        tl, tp, tt = run_epoch(model, train_dl, loss, opt, device)
        vl, vp, vt = run_epoch(model, val_dl, loss, None, device)
        sched.step()
        tm, vm = metrics(cfg.role, tp, tt, train_ds), metrics(cfg.role, vp, vt, val_ds)
        row = {"epoch": epoch + 1, "lr": opt.param_groups[0]["lr"], "train_loss": tl, "val_loss": vl, "seconds": time.time() - t0,
               **{f"train_{k}": v for k, v in tm.items()}, **{f"val_{k}": v for k, v in vm.items()}}
        new = not curves.exists() or epoch == 0
        with open(curves, "w" if new else "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(row))
            if new:
                w.writeheader()
            w.writerow(row)
        if vl < best:
            best, since_best = vl, 0
            torch.save({"model": model.state_dict(), "epoch": epoch, "val": vm}, best_path)
        else:
            since_best += 1
        torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(), "rng": torch.get_rng_state(),
                    "gen": g.get_state(), "np_rng": train_ds.rng.bit_generator.state, "epoch": epoch, "best": best, "since_best": since_best, "config": cfg.__dict__}, ckpt_path)
        log(f"{cfg.name} epoch {epoch + 1}/{cfg.epochs}: train {tl:.4f} val {vl:.4f} " + " ".join(f"{k} {v:.4g}" for k, v in vm.items()))
    plot_curves(curves, out / "curves.png", cfg.name)
    best_ck = torch.load(best_path, map_location="cpu", weights_only=False)
    summary = {"name": cfg.name, "role": cfg.role, "arch": cfg.arch, "width": cfg.width, "input_size": cfg.input_size, "normalisation": cfg.normalisation, "dataset": cfg.dataset_name(),
               "dataset_seed": train_ds.manifest["seed"], "seed": cfg.seed, "sector": cfg.sector, "macs": macs, "params": params,
               "best_epoch": best_ck["epoch"] + 1, "val": best_ck["val"], "scaling": train_ds.scaling, "frames": train_ds.frames,
               "image_size": train_ds.image_size, "fov_deg": train_ds.fov_deg, "train_images": len(train_ds) * train_ds.frames}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def main(argv=None):
    p = argparse.ArgumentParser(prog="bennunet-train", description="Train one bennunet network (resumes from its checkpoint).")
    p.add_argument("config", type=Path, help="config/training/<net>.toml")
    p.add_argument("--data", type=Path, default=Path("data/datasets"), help="directory of data sets written by `bennunet dataset`")
    p.add_argument("--out", type=Path, default=Path("data/training"), help="runs directory (checkpoints, curves, logs)")
    p.add_argument("--sector", type=int, help="sector of a per-sector net")
    p.add_argument("--epochs", type=int)
    p.add_argument("--max-train", type=int)
    p.add_argument("--device")
    a = p.parse_args(argv)
    cfg = NetConfig.load(a.config, sector=a.sector, epochs=a.epochs, max_train=a.max_train)
    if cfg.sector is not None and "{sector" not in cfg.name:
        cfg.name = f"{cfg.name}_s{cfg.sector:02}"
    s = train(cfg, a.data, a.out, a.device)
    print(json.dumps(s["val"]))


if __name__ == "__main__":
    main()
