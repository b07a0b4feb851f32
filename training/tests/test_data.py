"""The on-the-fly augmentations (de-shift residual, cut window, dihedral) against independent references."""

import numpy as np
import pytest

from bennunet_train.config import ConfigError, NetConfig
from bennunet_train.data import cut_mask, cut_window, dihedral, translate

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]


def test_translate_moves_content_and_fills_black():
    rng = np.random.default_rng(3)
    x = rng.random((2, 1, 9, 7))
    for dx, dy in [(0, 0), (2, -3), (-6, 8), (7, 0), (0, -9)]:
        want = np.zeros_like(x)
        for j in range(9):
            for i in range(7):
                ys, xs = j - dy, i - dx  # out(i, j) = in(i - dx, j - dy)
                if 0 <= ys < 9 and 0 <= xs < 7:
                    want[..., j, i] = x[..., ys, xs]
        assert np.array_equal(translate(x, dx, dy), want), (dx, dy)


def test_online_shift_is_refused_for_the_shift_net_and_out_of_range():
    with pytest.raises(ConfigError, match="online_shift_px"):
        NetConfig.load(ROOT / "config" / "training" / "shift.toml", online_shift_px=10.0)
    with pytest.raises(ConfigError, match="online_shift_px"):
        NetConfig.load(ROOT / "config" / "training" / "sector.toml", online_shift_px=500.0)
    assert NetConfig.load(ROOT / "config" / "training" / "sector.toml", online_shift_px=24.0).online_shift_px == 24.0


def test_dihedral_maps_the_label_where_the_pixel_went():
    # A lone bright pixel at a known place: after each symmetry the label must be the
    # offset from the centre of wherever that pixel now is (found by search, not by formula).
    h = w = 12
    for r, c in ((0, 0), (2, 8), (7, 3), (11, 5)):
        x = np.zeros((1, h, w), dtype=np.float32)
        x[0, r, c] = 1.0
        label = np.array([c + 0.5 - w / 2, r + 0.5 - h / 2], dtype=np.float32)
        seen = set()
        for k in range(8):
            y, got = dihedral(x, label, k)
            rr, cc = np.argwhere(y[0] == 1.0)[0]
            assert y.sum() == 1.0 and y.shape == x.shape
            assert np.allclose(got, [cc + 0.5 - w / 2, rr + 0.5 - h / 2]), (r, c, k)
            seen.add((int(rr), int(cc)))
        if (r, c) == (2, 8):
            assert len(seen) == 8  # a generic point has 8 distinct images


def test_dihedral_and_loss_are_refused_where_labels_or_losses_do_not_fit():
    cfg = NetConfig.load(ROOT / "config" / "training" / "shift.toml", online_dihedral=True, loss="l1")
    assert cfg.online_dihedral and cfg.loss == "l1"
    with pytest.raises(ConfigError, match="online_dihedral"):
        NetConfig.load(ROOT / "config" / "training" / "position.toml", sector=3, online_dihedral=True)
    with pytest.raises(ConfigError, match="loss"):
        NetConfig.load(ROOT / "config" / "training" / "sector.toml", loss="l1")
    with pytest.raises(ConfigError, match="loss"):
        NetConfig.load(ROOT / "config" / "training" / "shift.toml", loss="huber")


def test_optimizer_is_checked_by_name_and_learning_rate():
    cfg = NetConfig.load(ROOT / "config" / "training" / "position.toml", sector=3, optimizer="adamw", lr=2e-3)
    assert cfg.optimizer == "adamw"
    with pytest.raises(ConfigError, match="'optimizer'"):
        NetConfig.load(ROOT / "config" / "training" / "position.toml", sector=3, optimizer="adam")
    # an SGD rate (0.02, the other configs') left in place under AdamW: refused, naming the key
    with pytest.raises(ConfigError, match="'lr'.*AdamW"):
        NetConfig.load(ROOT / "config" / "training" / "sector.toml", optimizer="adamw")


def test_runs_saved_before_a_new_option_still_resume():
    from bennunet_train.train import saved_config

    cfg = NetConfig.load(ROOT / "config" / "training" / "shift.toml")
    old = {k: v for k, v in cfg.__dict__.items() if k not in ("online_dihedral", "loss")}
    assert saved_config(old) == cfg.__dict__
    assert saved_config({**old, "lr": cfg.lr * 2}) != cfg.__dict__
    changed = NetConfig.load(ROOT / "config" / "training" / "shift.toml", loss="l1")
    assert saved_config(old) != changed.__dict__  # the old run used the default loss


def test_a_suite_on_a_base_changes_only_what_it_states(tmp_path):
    from bennunet_train.suite import expand_suite

    cfg = ROOT / "config" / "training"
    (tmp_path / "base.toml").write_text(
        f'[[net]]\nconfig = "{cfg / "shift.toml"}"\nepochs = 3\nwidth = 8\n'
        f'[[net]]\nconfig = "{cfg / "position.toml"}"\nwidth = 8\nsectors = [1, 2]\n')
    (tmp_path / "next.toml").write_text(
        f'base = "base.toml"\n[[net]]\nconfig = "{cfg / "position.toml"}"\nepochs = 5\n'
        f'[[net]]\nconfig = "{cfg / "sector.toml"}"\n')
    base = {c.name: c for c in expand_suite(tmp_path / "base.toml", {})}
    got = {c.name: c for c in expand_suite(tmp_path / "next.toml", {})}
    assert list(got) == ["shift", "position_s01", "position_s02", "sector"]
    assert got["shift"] == base["shift"]
    assert (got["position_s02"].epochs, got["position_s02"].width) == (5, 8)  # laid over, key by key
    # bundle 7's suite: bundle 6's nets but for the fine-tuned sector and position nets
    b6 = {c.name: c.__dict__ for c in expand_suite(cfg / "suite_cpu_w8_nu.toml", {})}
    b7 = {c.name: c.__dict__ for c in expand_suite(cfg / "suite_cpu_w8_nu_ft.toml", {})}
    assert b6.keys() == b7.keys()
    changed = {n for n in b6 if b6[n] != b7[n]}
    assert changed == {"sector"} | {f"position_s{k:02}" for k in range(32)}
    assert all({k for k in b6[n] if b6[n][k] != b7[n][k]} == {"init_from", "epochs", "lr"} for n in changed)
    # the width-12 candidate's sector net drops bundle 7's fine-tuning source ("" = none)
    w12 = {c.name: c for c in expand_suite(cfg / "suite_cpu_w8_nu_cut12.toml", {})}
    assert (w12["sector"].init_from, w12["sector"].width, w12["sector"].online_cut) == (None, 12, 0.5)
    assert w12["position_s05"].__dict__ == b7["position_s05"]


def test_cut_mask_is_the_deshift_of_a_shifted_erased_frame():
    # Reference by composition: the frame holds the centred content moved by (sx, sy)
    # (translate), the eraser blackens its bands, the de-shift moves it back (translate,
    # black where nothing comes in); the pixels still lit are the mask.
    s = 16
    ones = np.ones((s, s))
    for sx, sy, band in [(0, 0, (0, 0, 0, 0)), (5, -3, (0, 0, 0, 0)), (-7, 9, (4, 0, 0, 0)), (3, 2, (0, 6, 5, 0)),
                         (0, 0, (0, 0, 0, 8)), (20, 0, (0, 0, 0, 0))]:
        frame = translate(ones, sx, sy)
        l, t, r, b = band
        frame[:, :l] = 0
        frame[:t, :] = 0
        frame[:, s - r:] = 0
        frame[s - b:, :] = 0
        want = translate(frame, -sx, -sy) > 0
        assert np.array_equal(cut_mask(s, sx, sy, 0.0, band), want), (sx, sy, band)


def test_cut_mask_turned_half_a_turn_is_the_unturned_mask_rotated():
    # The frame pixel of centred offset q is R q + shift: with R = -1 the mask is the
    # unturned one's point reflection through the centre.
    s = 20
    for sx, sy, band in [(4, -6, (0, 3, 0, 0)), (-9, 2, (5, 0, 0, 7))]:
        assert np.array_equal(cut_mask(s, sx, sy, np.pi, band), np.rot90(cut_mask(s, sx, sy, 0.0, band), 2))
    # Unshifted and unerased, any turn keeps the inscribed disc and loses at most the corners.
    rng = np.random.default_rng(4)
    c = np.arange(s) + 0.5 - s / 2
    disc = np.hypot(*np.meshgrid(c, c)) < s / 2 - 1
    for turn in rng.uniform(0, 2 * np.pi, 5):
        m = cut_mask(s, 0.0, 0.0, turn, (0, 0, 0, 0))
        assert m[disc].all() and m.mean() >= np.pi / 4 - 0.05


def test_cut_window_only_blackens_and_is_refused_where_it_does_not_fit():
    rng = np.random.default_rng(5)
    x = rng.random((1, 24, 24)) + 0.1
    for _ in range(20):
        y = cut_window(x, rng, 10.0, 0.5)
        assert ((y == x) | (y == 0)).all() and (y > 0).any()
    with pytest.raises(ConfigError, match="online_cut"):
        NetConfig.load(ROOT / "config" / "training" / "shift.toml", online_cut=0.5)
    with pytest.raises(ConfigError, match="online_cut_eraser"):
        NetConfig.load(ROOT / "config" / "training" / "sector.toml", online_cut_eraser=1.5)
