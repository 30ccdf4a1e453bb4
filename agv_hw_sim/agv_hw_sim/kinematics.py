"""Differential-drive kinematics, paper Eq. (1) and (2): pure numpy, no rclpy.

Symbols follow the paper: ``r`` wheel radius [m], ``s`` the distance between a wheel
and the AGV centre (half the wheel separation) [m], ``phi_r``/``phi_l`` right/left
wheel angles [rad]. Right-wheel arguments come first, as in the paper's matrices.

The paper prints the velocity map of Eq. (1) as ``(r/2)·[[1, 1], [1, -1]]`` for both
rows; dimensionally the ω row must carry ``1/s``:

    V = r/2 · (φ̇_R + φ̇_L),    ω = r/(2s) · (φ̇_R − φ̇_L)

and likewise Δθ = r/(2s)·(Δφ_r − Δφ_l) in Eq. (2). This module implements the fixed
form (the "1/s fix").
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from agv_hw_sim.errors import AgvHwSimError
from agv_msgs_py.geometry import wrap_angle

FloatArray = npt.NDArray[np.float64]

#: Below this |Δθ| [rad] the arc is integrated with its series expansion.
_SMALL_TURN_RAD = 1e-9

INTEGRATION_METHODS = ("exact", "paper")


class KinematicsError(AgvHwSimError, ValueError):
    """Invalid kinematic parameter (non-positive radius or separation, unknown method)."""


def _check_geometry(wheel_radius_m: float, half_separation_m: float) -> None:
    if not (wheel_radius_m > 0.0 and math.isfinite(wheel_radius_m)):
        raise KinematicsError(f"wheel_radius_m must be finite and > 0, got {wheel_radius_m}")
    if not (half_separation_m > 0.0 and math.isfinite(half_separation_m)):
        raise KinematicsError(
            f"half_separation_m must be finite and > 0, got {half_separation_m}")


def wheel_rates_to_twist(phidot_r: float, phidot_l: float, wheel_radius_m: float,
                         half_separation_m: float) -> tuple[float, float]:
    """Wheel rates [rad/s] → (V [m/s], ω [rad/s]); paper Eq. (1) with the 1/s fix.

    Eq. (1) and Eq. (2) are one linear map (rates in, rates out; or increments in,
    increments out): :func:`wheel_increments_to_motion` computes it for both.
    """
    return wheel_increments_to_motion(phidot_r, phidot_l, wheel_radius_m, half_separation_m)


def twist_to_wheel_rates(v: float, w: float, wheel_radius_m: float,
                         half_separation_m: float) -> tuple[float, float]:
    """(V [m/s], ω [rad/s]) → (φ̇_R, φ̇_L) [rad/s]: the inverse of Eq. (1)."""
    _check_geometry(wheel_radius_m, half_separation_m)
    phidot_r = (v + half_separation_m * w) / wheel_radius_m
    phidot_l = (v - half_separation_m * w) / wheel_radius_m
    return float(phidot_r), float(phidot_l)


def wheel_increments_to_motion(d_phi_r: float, d_phi_l: float, wheel_radius_m: float,
                               half_separation_m: float) -> tuple[float, float]:
    """Wheel angle increments [rad] → (Δs [m], Δθ [rad]); paper Eq. (2) with the 1/s fix."""
    _check_geometry(wheel_radius_m, half_separation_m)
    ds = 0.5 * wheel_radius_m * (d_phi_r + d_phi_l)
    # Eq. (1)/(2) print r/2 here; the ω / Δθ row needs r/(2s) to be an angle (rate).
    dtheta = 0.5 * wheel_radius_m * (d_phi_r - d_phi_l) / half_separation_m
    return float(ds), float(dtheta)


def arc_displacement(theta: float, ds: float, dtheta: float) -> tuple[float, float]:
    """World-frame (ΔX, ΔY) [m] of an arc of length ``ds`` turning by ``dtheta`` from ``theta``.

    Exact integration of Eq. (1) for constant (V, ω) over the step: the chord of the
    arc, of length 2·Δs/Δθ·sin(Δθ/2), points along θ + Δθ/2.
    """
    half = 0.5 * dtheta
    if abs(dtheta) < _SMALL_TURN_RAD:
        chord = ds * (1.0 - half * half / 6.0)  # sin(h)/h series
    else:
        chord = ds * math.sin(half) / half
    heading = theta + half
    return chord * math.cos(heading), chord * math.sin(heading)


def integrate_pose(pose: npt.ArrayLike, d_phi_r: float, d_phi_l: float, wheel_radius_m: float,
                   half_separation_m: float, method: str = "exact") -> FloatArray:
    """Pose (x, y, θ) after wheel increments (Δφ_r, Δφ_l) [rad]; θ wrapped to (−π, π].

    ``method="exact"`` integrates the arc (:func:`arc_displacement`), ``"paper"`` uses
    Eq. (2) as printed: ΔX = Δs·cos(θ + Δθ), ΔY = Δs·sin(θ + Δθ).
    """
    x, y, theta = (float(c) for c in np.asarray(pose, dtype=float).reshape(3))
    ds, dtheta = wheel_increments_to_motion(d_phi_r, d_phi_l, wheel_radius_m, half_separation_m)
    if method == "exact":
        dx, dy = arc_displacement(theta, ds, dtheta)
    elif method == "paper":
        dx, dy = ds * math.cos(theta + dtheta), ds * math.sin(theta + dtheta)
    else:
        raise KinematicsError(f"unknown integration method {method!r}; use one of "
                              f"{list(INTEGRATION_METHODS)}")
    return np.array([x + dx, y + dy, wrap_angle(theta + dtheta)])


def integrate_wheel_angles(pose: npt.ArrayLike, phi_r: npt.ArrayLike, phi_l: npt.ArrayLike,
                           wheel_radius_m: float, half_separation_m: float,
                           method: str = "exact") -> FloatArray:
    """Dead-reckon a sequence of cumulative wheel angles [rad] into an (N, 3) pose array.

    Row 0 is ``pose`` (at the first angles); row k integrates the increments k−1 → k.
    """
    r = np.asarray(phi_r, dtype=float).reshape(-1)
    l_ = np.asarray(phi_l, dtype=float).reshape(-1)
    if r.shape != l_.shape:
        raise KinematicsError(f"phi_r and phi_l differ in length ({r.size} vs {l_.size})")
    out = np.empty((r.size, 3))
    if r.size == 0:
        return out
    out[0] = np.asarray(pose, dtype=float).reshape(3)
    for k in range(1, r.size):
        out[k] = integrate_pose(out[k - 1], r[k] - r[k - 1], l_[k] - l_[k - 1],
                                wheel_radius_m, half_separation_m, method)
    return out
