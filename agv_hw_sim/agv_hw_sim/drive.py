"""Drive train: (V, ω) command → wheel rates with speed/acceleration limits and motor lag.

Design notes: ``docs/design.md`` (drive.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agv_msgs_py import robot
from agv_msgs_py.config import param, validate_fields
from agv_msgs_py.diff_drive import twist_to_wheel_rates, wheel_rates_to_twist
from agv_msgs_py.robot_description import RobotDescription


@dataclass(frozen=True)
class DriveConfig:
    """Drive parameters (ROS parameters under the ``drive.`` prefix in the sim node)."""

    max_wheel_speed_rad_s: float = param(robot.MAX_WHEEL_SPEED_RAD_S, "Wheel speed limit [rad/s]",
                                         min=0.1, max=1000.0)
    max_wheel_accel_rad_s2: float = param(robot.MAX_WHEEL_ACCEL_RAD_S2,
                                          "Wheel acceleration limit [rad/s^2]",
                                          min=0.1, max=10000.0)
    motor_time_constant_s: float = param(robot.MOTOR_TIME_CONSTANT_S,
                                         "First-order motor lag tau [s] (0 = none)",
                                         min=0.0, max=5.0)
    slip_sigma: float = param(
        0.0, "Wheel slip: each wheel's rolled distance gains a random walk of this relative "
        "standard deviation per metre rolled (0.005 = 0.5 % over 1 m; the encoders count the "
        "wheel angle, the body moves with the slipped distance; 0 = none)", min=0.0, max=0.2)

    def __post_init__(self) -> None:
        validate_fields(self)


def saturate_wheel_rates(phidot_r: float, phidot_l: float, max_rate: float
                         ) -> tuple[float, float]:
    """Scale both wheel rates by one factor so that neither exceeds ``max_rate`` [rad/s]."""
    peak = max(abs(phidot_r), abs(phidot_l))
    if peak <= max_rate or peak == 0.0:
        return phidot_r, phidot_l
    k = max_rate / peak
    return phidot_r * k, phidot_l * k


class DifferentialDrive:
    """Wheel-rate state of the two motors; :meth:`step` returns the wheel increments.

    ``robot`` is the geometry the drive converts commands (V, ω) to wheel rates with.
    """

    def __init__(self, config: DriveConfig, robot: RobotDescription | None = None) -> None:
        self.config = config
        self.robot = RobotDescription() if robot is None else robot
        self._rates = np.zeros(2)  # (right, left) [rad/s]

    def reset(self) -> None:
        """Stop both wheels immediately."""
        self._rates[:] = 0.0

    @property
    def wheel_rates(self) -> tuple[float, float]:
        """Current (φ̇_R, φ̇_L) [rad/s]."""
        return float(self._rates[0]), float(self._rates[1])

    def twist(self) -> tuple[float, float]:
        """(V [m/s], ω [rad/s]) of the current wheel rates under ``robot`` (paper Eq. 1)."""
        return wheel_rates_to_twist(self._rates[0], self._rates[1], self.robot.wheel_radius_m,
                                    self.robot.half_separation_m)

    def target_wheel_rates(self, v_cmd: float, w_cmd: float) -> tuple[float, float]:
        """Commanded (V, ω) → speed-saturated target (φ̇_R, φ̇_L) [rad/s]."""
        r, l_ = twist_to_wheel_rates(v_cmd, w_cmd, self.robot.wheel_radius_m,
                                     self.robot.half_separation_m)
        return saturate_wheel_rates(r, l_, self.config.max_wheel_speed_rad_s)

    def step(self, dt: float, v_cmd: float, w_cmd: float) -> tuple[float, float]:
        """Advance by ``dt`` [s] towards the command; returns (Δφ_R, Δφ_L) [rad]."""
        if not dt > 0.0:
            return 0.0, 0.0
        cfg = self.config
        target_r, target_l = self.target_wheel_rates(v_cmd, w_cmd)
        tau = cfg.motor_time_constant_s
        gain = 1.0 if tau <= 0.0 else -math.expm1(-dt / tau)
        old_r, old_l = float(self._rates[0]), float(self._rates[1])
        delta_r, delta_l = (target_r - old_r) * gain, (target_l - old_l) * gain
        peak = max(abs(delta_r), abs(delta_l))
        limit = cfg.max_wheel_accel_rad_s2 * dt
        if peak > limit:  # both wheels scaled alike: the turn's curvature is kept
            f = limit / peak
            delta_r, delta_l = delta_r * f, delta_l * f
        new_r, new_l = old_r + delta_r, old_l + delta_l
        self._rates = np.array([new_r, new_l])
        return 0.5 * (old_r + new_r) * dt, 0.5 * (old_l + new_l) * dt

