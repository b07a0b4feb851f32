"""The on-the-fly de-shift residual (online_shift_px) against an independent reference."""

import numpy as np
import pytest

from bennunet_train.config import ConfigError, NetConfig
from bennunet_train.data import translate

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
