"""Planar geometry shared by every core: pure numpy, no rclpy.

Conventions (REP 103): x forward, y left, yaw counter-clockwise from +x, radians.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def wrap_angle(angle: float) -> float:
    """Wrap an angle to (−π, π] [rad]."""
    wrapped = math.atan2(math.sin(angle), math.cos(angle))
    # atan2 returns [−π, π]; map −π to +π so the interval is half-open on the left.
    return math.pi if wrapped == -math.pi else wrapped


def wrap_angles(angles: npt.ArrayLike) -> FloatArray:
    """Vectorized :func:`wrap_angle` [rad]."""
    a = np.arctan2(np.sin(angles), np.cos(angles))
    return np.where(a == -np.pi, np.pi, a)


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of a rotation by ``yaw`` [rad] about +z."""
    half = 0.5 * yaw
    return (0.0, 0.0, math.sin(half), math.cos(half))


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw [rad] of a quaternion (the z-axis rotation of its ZYX Euler angles)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def rotation(theta: float) -> FloatArray:
    """2×2 rotation matrix R(θ) taking body-frame vectors to the world frame."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def compose(pose: npt.ArrayLike, local: npt.ArrayLike) -> FloatArray:
    """Pose ``pose`` ⊕ ``local``: both (x, y, θ); result in ``pose``'s parent frame."""
    x, y, th = np.asarray(pose, dtype=float)
    lx, ly, lth = np.asarray(local, dtype=float)
    c, s = math.cos(th), math.sin(th)
    return np.array([x + c * lx - s * ly, y + s * lx + c * ly, wrap_angle(th + lth)])


def transform_points(pose: npt.ArrayLike, points: npt.ArrayLike) -> FloatArray:
    """Map (N, 2) points from the frame at ``pose`` (x, y, θ) into its parent frame."""
    x, y, th = np.asarray(pose, dtype=float)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    c, s = math.cos(th), math.sin(th)
    out = np.empty_like(pts)
    out[:, 0] = x + c * pts[:, 0] - s * pts[:, 1]
    out[:, 1] = y + s * pts[:, 0] + c * pts[:, 1]
    return out


def covariance_ellipse(cov: npt.ArrayLike, n_sigma: float = 2.0) -> tuple[float, float, float]:
    """Semi-axes (a ≥ b) [m] and orientation [rad] of the n-σ ellipse of a 2×2 covariance."""
    c = np.asarray(cov, dtype=float).reshape(2, 2)
    c = 0.5 * (c + c.T)
    evals, evecs = np.linalg.eigh(c)
    evals = np.clip(evals, 0.0, None)
    a = n_sigma * math.sqrt(evals[1])
    b = n_sigma * math.sqrt(evals[0])
    angle = math.atan2(evecs[1, 1], evecs[0, 1])
    return a, b, angle
