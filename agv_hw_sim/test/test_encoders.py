"""Encoder quantization bound and slip model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agv_hw_sim.encoders import (
    EncoderConfig,
    WheelEncoders,
    angle_to_ticks,
    quantize_angle,
    ticks_to_angle,
)
from agv_msgs_py.config import ConfigError


def test_tick_counts_hand_values() -> None:
    assert angle_to_ticks(2.0 * math.pi, 4096) == 4096
    assert angle_to_ticks(math.pi / 2 + 1e-9, 4096) == 1024
    assert angle_to_ticks(math.pi / 2 - 1e-6, 4096) == 1023
    assert angle_to_ticks(-1e-9, 4096) == -1  # a counter floors: one tick back
    assert ticks_to_angle(2048, 4096) == pytest.approx(math.pi)


@pytest.mark.parametrize("ticks_per_rev", [16, 1000, 4096])
def test_quantization_error_bound(ticks_per_rev: int) -> None:
    tick = 2.0 * math.pi / ticks_per_rev
    angles = np.random.default_rng(0).uniform(-200.0, 200.0, 10_000)
    err = angles - quantize_angle(angles, ticks_per_rev)
    assert np.all(err >= 0.0)
    assert np.all(err < tick * (1 + 1e-12))
    assert err.max() > 0.9 * tick  # the bound is tight


def test_encoders_without_slip_count_the_true_motion() -> None:
    cfg = EncoderConfig(ticks_per_rev=4096, slip_sigma=0.0)
    enc = WheelEncoders(cfg, np.random.default_rng(0))
    steps = np.random.default_rng(1).uniform(-0.05, 0.1, size=(500, 2))
    for dl, dr in steps:
        enc.advance(dl, dr)
    true = steps.sum(axis=0)
    assert enc.counted_angles == pytest.approx(true, abs=1e-12)
    err = true - enc.angles()
    assert np.all((err >= 0.0) & (err < cfg.tick_rad))
    assert np.array_equal(enc.ticks(), np.floor(true / cfg.tick_rad).astype(np.int64))


def test_slip_noise_is_seeded_and_relative() -> None:
    cfg = EncoderConfig(slip_sigma=0.05)
    runs = []
    for _ in range(2):
        enc = WheelEncoders(cfg, np.random.default_rng(9))
        for _ in range(1000):
            enc.advance(0.01, 0.01)
        runs.append(enc.counted_angles)
    assert np.array_equal(runs[0], runs[1])
    # Sum of 1000 steps of 0.01·(1 + ε), σ_ε = 0.05 → total 10 ± 0.0158 (1σ).
    assert runs[0] != pytest.approx([10.0, 10.0], abs=1e-6)
    assert runs[0] == pytest.approx([10.0, 10.0], abs=0.08)


def test_invalid_config() -> None:
    with pytest.raises(ConfigError, match="ticks_per_rev"):
        EncoderConfig(ticks_per_rev=0)
