"""The lever study's pieces (bennunet_train.levers) and the eval breakdown's plot
(bennunet_train.evalplot), against independent expectations."""

from __future__ import annotations

import numpy as np
import torch

from bennunet_train.evalplot import binned, where_plot
from bennunet_train.levers import SectorHeadNet, overlap_sector, sector_of


def unit(lat, lon):
    la, lo = np.radians(lat), np.radians(lon)
    return np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], axis=-1)


def test_each_frame_trains_only_the_head_of_its_sector():
    torch.manual_seed(0)
    net = SectorHeadNet(width=4, n_aux=1)
    x, aux = torch.rand(3, 1, 112, 112), torch.rand(3, 1)
    out = net(x, aux, torch.tensor([5, 5, 17]))
    assert out.shape == (3, 36)
    out[:, 32:].sum().backward()
    touched = {int(s) for s in torch.nonzero(net.w1.grad.abs().sum(dim=(1, 2)) > 0)}
    assert touched == {5, 17}
    # a frame's head output is the same whatever the other frames' heads are
    with torch.no_grad():
        a = net(x, aux, torch.tensor([5, 9, 17]))[0]
        b = net(x, aux, torch.tensor([5, 5, 5]))[0]
    assert torch.allclose(a, b)


def test_overlap_picks_only_sectors_within_the_margin():
    rng = np.random.default_rng(3)
    lat = np.degrees(np.arcsin(rng.uniform(-0.95, 0.95, 4000)))
    lon = rng.uniform(0, 360, 4000)
    d = unit(lat, lon)
    assert (overlap_sector(d, 0.0, rng) == sector_of(d)).all()
    margin = 10.0
    picked = overlap_sector(d, margin, rng)
    lat_bin, lon_bin = picked // 8, picked % 8
    # the picked sector's bounds widened by the margin (longitude by margin / cos(lat))
    lat_ok = (lat >= -90 + 45 * lat_bin - margin - 1e-9) & (lat <= -45 + 45 * lat_bin + margin + 1e-9)
    dlon = (lon - 45 * lon_bin - 22.5 + 180) % 360 - 180
    lon_ok = np.abs(dlon) <= 22.5 + margin / np.maximum(np.cos(np.radians(lat)), 0.2) + 1e-6
    assert (lat_ok & lon_ok).all()
    # near a border both sides get frames; deep inside a sector only its own head
    centre = unit(np.full(200, 22.5), np.full(200, 22.5))
    assert set(overlap_sector(centre, margin, rng)) == {sector_of(centre[:1])[0]}
    border = unit(np.full(400, 20.0), np.full(400, 45.0))
    assert set(overlap_sector(border, margin, rng)) == {16 + 0, 16 + 1}


def test_where_plot_bins_like_the_eval_breakdown(tmp_path):
    # independent expectation: phase bins of 30 deg with errors 1, 2, 3, 4 % and every
    # third frame in the wrong sector
    rows = []
    for k in range(120):
        phase = 15 + 30 * (k % 4)
        rows.append({"variant": "int8", "status": "ok", "true_sector": "3", "sector": "3" if k % 3 else "4",
                     "position_err_pct": str(1 + k % 4), "range_m": str(6000 + 100 * k), "phase_deg": str(phase),
                     "border_deg": str(k % 20)})
    x = np.array([float(r["phase_deg"]) for r in rows])
    err = np.array([float(r["position_err_pct"]) for r in rows])
    ok = np.array([r["true_sector"] == r["sector"] for r in rows], dtype=float)
    b = binned(x, err, ok, [0, 30, 60, 90, 120, 180])
    assert [v[1] for v in b] == [1.0, 2.0, 3.0, 4.0]
    assert [v[3] for v in b] == [30, 30, 30, 30]
    assert all(abs(v[2] - 2 / 3) < 0.05 for v in b)
    p = where_plot("int8", rows, tmp_path)
    assert p is not None and p.stat().st_size > 5_000
    # a CSV written before the breakdown's columns is left out, not an error
    old = [{k: v for k, v in r.items() if k not in ("phase_deg", "border_deg")} for r in rows]
    assert where_plot("int8", old, tmp_path) is None


def test_the_exported_graphs_compute_what_the_trained_net_does():
    """trunk.Trunk + the sector head, and trunk.Head per sector, after the batch norm is
    folded (export), against SectorHeadNet's own trunk / regress in eval mode."""
    import copy

    from bennunet_train.models import fold_batchnorm
    from bennunet_train.trunk import Head, Trunk

    torch.manual_seed(1)
    net = SectorHeadNet(width=4, n_aux=4)
    # non-trivial batch-norm statistics, so that folding them matters
    net.train()
    with torch.no_grad():
        for _ in range(3):
            net(torch.rand(8, 1, 112, 112), torch.rand(8, 4), torch.zeros(8, dtype=torch.long))
    net.eval()
    x, aux = torch.rand(5, 1, 112, 112), torch.randn(5, 4)
    folded = fold_batchnorm(copy.deepcopy(net)).eval()
    with torch.no_grad():
        f, logits = net.trunk(x, aux)
        feats = torch.cat([Trunk(folded.convs)(x), aux], 1)
        assert torch.allclose(feats, f, atol=1e-4)
        head = torch.nn.Sequential(folded.fc1, torch.nn.ReLU(), folded.head)
        assert torch.allclose(head(feats), logits, atol=1e-4)
        for s in (0, 13, 31):
            h = Head(net.w1[s], net.b1[s], net.w2[s], net.b2[s])
            want = net.regress(f, torch.full((5,), s))
            assert torch.allclose(h(feats), want, atol=1e-4)


def test_one_range_constant_reads_every_camera(tmp_path):
    """K (range = K / apparent radius) is stated at MapCam's focal length and scaled by each
    frame's: the same body seen by MapCam at 6-20 km and by SamCam at 1-3 km gives one K,
    that of its radius (a silhouette radius of the procedural asteroid, 236-262 m, times
    MapCam's 3,232 px focal length at 224 px), and the training's range base is the true
    range on either camera's frames."""
    import os
    import subprocess
    from pathlib import Path

    from bennunet_train.levers import K_FOV_DEG, Arm, FrameSet, fit_k

    root = Path(__file__).resolve().parents[2]
    binary = Path(os.environ.get("BENNUNET_BIN", root / "target" / "release" / "bennunet"))
    assert binary.exists(), f"{binary}: run `cargo build --release` first (or set BENNUNET_BIN)"
    spec = root / "config" / "datasets" / "sr_rr_br.toml"
    arm = Arm({"label": "k", "slug": "k", "input": "descale", "heads": "sector"}, {})
    ks, sets = {}, {}
    for preset in ("mapcam", "samcam"):
        subprocess.run([str(binary), "dataset", str(spec), "--set", f"name=k_{preset}", "--preset", preset, "--shape", "procedural",
                        "--count", "48", "--test-count", "1", "--set", "sun.max_phase_deg=60", "--out", str(tmp_path)],
                       check=True, cwd=root, capture_output=True)
        sets[preset] = FrameSet(tmp_path / f"k_{preset}", ("train", "val"), log=lambda *_: None)
        ks[preset] = fit_k(arm, sets[preset])
    f_ref = 112.0 / np.tan(np.radians(K_FOV_DEG) / 2)
    for preset, k in ks.items():
        assert 200.0 * f_ref < k < 290.0 * f_ref, (preset, k / f_ref)
    assert abs(ks["samcam"] / ks["mapcam"] - 1.0) < 0.05, ks
    # one K for both: the log-range base is the true range within a few per cent on each
    both = FrameSet([tmp_path / "k_mapcam", tmp_path / "k_samcam"], ("train", "val"), log=lambda *_: None)
    k = fit_k(arm, both)
    _, _, base = arm.prepare(both, np.arange(len(both)), k, None, noise=False)
    err = np.abs(np.exp(base.cpu().numpy()) / both.range - 1.0)
    mapcam = both.fov_deg < 10.0
    assert mapcam.any() and (~mapcam).any()
    assert np.median(err[mapcam]) < 0.05 and np.median(err[~mapcam]) < 0.05, (np.median(err[mapcam]), np.median(err[~mapcam]))


def test_the_crop_blur_is_the_gaussian_of_its_taps():
    """levers.blur (the flight side's `Descaler::blur_crop` rule): a lit point spreads as
    the outer product of a Gaussian written from its formula, R = ceil(3 sigma) taps each
    side, summing to 1 away from the edges; the zero padding loses what falls beyond."""
    import math

    from bennunet_train.levers import blur, gaussian_taps

    for sigma in (0.5, 0.8, 1.7):
        r = math.ceil(3 * sigma)
        g = np.exp(-np.arange(-r, r + 1) ** 2 / (2 * sigma * sigma))
        g /= g.sum()
        assert len(gaussian_taps(sigma)) == 2 * r + 1
        x = torch.zeros(1, 1, 112, 112)
        x[0, 0, 40, 56] = 1.0
        x[0, 0, 60, 1] = 1.0
        y = blur(x, sigma)[0, 0].numpy()
        want = np.zeros((112, 112))
        for (py, px) in ((40, 56), (60, 1)):
            for dy in range(-r, r + 1):
                for dx in range(-r, r + 1):
                    if 0 <= px + dx < 112:
                        want[py + dy, px + dx] += g[dy + r] * g[dx + r]
        assert np.abs(y - want).max() < 1e-6, sigma
        assert abs(y.sum() - (1.0 + g[r - 1:].sum())) < 1e-5, sigma


def test_a_recovered_bundle_computes_what_its_int8_graphs_do(tmp_path):
    """recover-trunk on the committed trunk bundle: the float SectorHeadNet it writes
    gives the int8 graphs' own outputs (onnxruntime, the reference) to their quantisation
    error, features, sector logits and three position heads alike, on the crops the
    bundle's de-scale makes of the committed sample frames (cross/frames, with the
    manifest's crop blur); another sector's head is far off."""
    import json
    import shutil
    from pathlib import Path

    from bennunet_train.levers import Arm, FrameSet
    from bennunet_train.recover import recover
    from bennunet_train.trunk import run_onnx

    root = Path(__file__).resolve().parents[2]
    bundle = root / "models" / "trunk"
    model, trunk = recover(bundle)
    d = trunk["descale"]
    # the sample as a set: its labels and images, and a manifest that says it is complete
    frames = tmp_path / "frames"
    shutil.copytree(root / "cross" / "frames", frames)
    (frames / "manifest.json").write_text(json.dumps({"format": 1, "status": "complete"}))
    fs = FrameSet(frames, ("train", "val", "test"), 32, log=lambda *_: None)
    arm = Arm({"label": "r", "input": "descale", "sun": True, "heads": "sector", "crop_blur_px": d.get("blur_sigma_px", 0.0)}, {})
    x, aux, _ = arm.prepare(fs, np.arange(len(fs)), float(d["range_k_m_px"]), None, noise=False)
    n = len(fs)
    with torch.no_grad():
        f, logits = model.trunk(x, aux)

    # the graphs' input names are export-trunk's: the crop, then the heads' features + aux
    run = lambda name, inp: run_onnx(bundle / f"{name}.int8.onnx", "features" if "head" in name else "descaled_crop", inp)
    rel = lambda a, b: np.abs(a - b).mean() / np.abs(a).mean()
    feats = run("trunk", x.numpy())
    assert rel(feats, f[:, :feats.shape[1]].numpy()) < 0.10
    fa = np.concatenate([feats, aux.numpy()], 1)
    assert rel(run("sector_head", fa), logits.numpy()) < 0.10
    for s in (0, 13, 31):
        with torch.no_grad():
            pos = model.regress(f, torch.full((n,), s))
        assert rel(run(f"position_head_s{s:02d}", fa), pos.numpy()) < 0.10, s
    with torch.no_grad():
        other = model.regress(f, torch.full((n,), 12))
    assert rel(run("position_head_s13", fa), other.numpy()) > 0.3
