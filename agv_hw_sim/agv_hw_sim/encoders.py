"""Wheel encoders: cumulative wheel angles quantized to ticks, optional slip noise.

Pure numpy. An incremental encoder counts whole ticks: the reported angle is
``floor(φ / tick) · tick`` with ``tick = 2π / ticks_per_rev``, so the quantization
error lies in [0, tick) [rad]. Slip is modelled as a multiplicative error between
the rolling (ground-truth) wheel motion and the counted rotation:
``Δφ_enc = Δφ_true · (1 + ε)``, ε ~ N(0, slip_sigma²) per step (0 = no slip).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agv_msgs_py import robot
from agv_msgs_py.config import param, validate_fields

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class EncoderConfig:
    """Encoder parameters (ROS parameters under the ``encoder.`` prefix in the sim node)."""

    ticks_per_rev: int = param(robot.ENCODER_TICKS_PER_REV, "Encoder ticks per wheel revolution",
                               min=1, max=10_000_000, read_only=True)
    slip_sigma: float = param(0.0, "Relative slip noise sigma per physics step (0 = none)",
                              min=0.0, max=0.5)

    def __post_init__(self) -> None:
        validate_fields(self)

    @property
    def tick_rad(self) -> float:
        """Angle of one tick [rad]."""
        return 2.0 * math.pi / self.ticks_per_rev


def angle_to_ticks(angle_rad: npt.ArrayLike, ticks_per_rev: int) -> npt.NDArray[np.int64]:
    """Tick count of a cumulative wheel angle [rad]: floor(φ · ticks_per_rev / 2π)."""
    a = np.asarray(angle_rad, dtype=float)
    return np.floor(a * (ticks_per_rev / (2.0 * math.pi))).astype(np.int64)


def ticks_to_angle(ticks: npt.ArrayLike, ticks_per_rev: int) -> FloatArray:
    """Angle [rad] of a tick count."""
    return np.asarray(ticks, dtype=float) * (2.0 * math.pi / ticks_per_rev)


def quantize_angle(angle_rad: npt.ArrayLike, ticks_per_rev: int) -> FloatArray:
    """Encoder reading [rad] of a true cumulative angle: error in [0, 2π/ticks_per_rev)."""
    return ticks_to_angle(angle_to_ticks(angle_rad, ticks_per_rev), ticks_per_rev)


class WheelEncoders:
    """Two encoders (left, right) integrating the true wheel motion with optional slip."""

    def __init__(self, config: EncoderConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._counted = np.zeros(2)  # (left, right) rotation seen by the encoders [rad]

    def advance(self, d_phi_l: float, d_phi_r: float) -> None:
        """Accumulate the true wheel increments [rad] of one step (slip applied)."""
        d = np.array([d_phi_l, d_phi_r], dtype=float)
        if self.config.slip_sigma > 0.0:
            d = d * (1.0 + self._rng.normal(0.0, self.config.slip_sigma, 2))
        self._counted += d

    @property
    def counted_angles(self) -> FloatArray:
        """Unquantized (left, right) angles seen by the encoders [rad]."""
        return self._counted.copy()

    def ticks(self) -> npt.NDArray[np.int64]:
        """(left, right) tick counts."""
        return angle_to_ticks(self._counted, self.config.ticks_per_rev)

    def angles(self) -> FloatArray:
        """(left, right) quantized encoder angles [rad]."""
        return quantize_angle(self._counted, self.config.ticks_per_rev)
