"""The dense EKF-SLAM baseline: how common Python EKF-SLAM code does paper Eq. (7).

Design notes: ``docs/design.md`` (tests/support/dense_ekf.py).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from agv_msgs_py.diff_drive import arc_jacobians
from agv_msgs_py.geometry import wrap_angle

FloatArray = npt.NDArray[np.float64]


class DenseEkfSlam:
    """Textbook dense EKF-SLAM over a given state (x, P) and an ``agv_slam`` SlamConfig."""

    def __init__(self, x: npt.ArrayLike, P: npt.ArrayLike, cfg: object) -> None:
        self.x = np.array(x, dtype=float)
        self.P = np.array(P, dtype=float)
        self.cfg = cfg

    @property
    def n_landmarks(self) -> int:
        return (self.x.size - 3) // 2

    def predict(self, d_phi_r: float, d_phi_l: float) -> None:
        """Eq. (7)-(8) with full-size Fx, A and the noise map."""
        c = self.cfg
        N = self.x.size
        f, A_x, W = arc_jacobians(float(self.x[2]), d_phi_r, d_phi_l,
                                  c.robot.wheel_radius_m, c.robot.half_separation_m)  # type: ignore[attr-defined]
        var = c.noise.wheel_var_per_rad  # type: ignore[attr-defined]
        floor2 = c.noise.wheel_floor_rad ** 2  # type: ignore[attr-defined]
        Q = np.diag([var * abs(d_phi_r) + floor2, var * abs(d_phi_l) + floor2])
        Fx = np.hstack([np.eye(3), np.zeros((3, N - 3))])
        self.x = self.x + Fx.T @ f
        self.x[2] = wrap_angle(self.x[2])
        A = np.eye(N) + Fx.T @ (A_x - np.eye(3)) @ Fx
        self.P = A @ self.P @ A.T + Fx.T @ W @ Q @ W.T @ Fx

    def update(self, j: int, z: npt.ArrayLike) -> None:
        """One range-bearing observation of landmark ``j``: K = P Hᵀ S⁻¹, P = (I − K H) P."""
        c = self.cfg
        N = self.x.size
        X, Y, th = self.x[:3]
        mx, my = c.robot.laser_mount_x_m, c.robot.laser_mount_y_m  # type: ignore[attr-defined]
        ct, st = math.cos(th), math.sin(th)
        sx, sy = X + ct * mx - st * my, Y + st * mx + ct * my
        dsx, dsy = -st * mx - ct * my, ct * mx - st * my  # ∂S/∂θ
        a = 3 + 2 * j
        dx, dy = self.x[a] - sx, self.x[a + 1] - sy
        q = dx * dx + dy * dy
        rng = math.sqrt(q)
        zhat = np.array([rng, math.atan2(dy, dx) - th - c.robot.laser_mount_yaw_rad])  # type: ignore[attr-defined]
        H = np.zeros((2, N))
        H[0, 0], H[0, 1] = -dx / rng, -dy / rng
        H[0, 2] = -(dx * dsx + dy * dsy) / rng
        H[1, 0], H[1, 1] = dy / q, -dx / q
        H[1, 2] = (dy * dsx - dx * dsy) / q - 1.0
        H[0, a], H[0, a + 1] = dx / rng, dy / rng
        H[1, a], H[1, a + 1] = -dy / q, dx / q
        R = np.diag([c.noise.range_sigma_m ** 2, c.noise.bearing_sigma_rad ** 2])  # type: ignore[attr-defined]
        S = H @ self.P @ H.T + R
        K = self.P @ H.T @ np.linalg.inv(S)
        zz = np.asarray(z, dtype=float).reshape(2)
        nu = zz - zhat
        nu[1] = wrap_angle(nu[1])
        self.x = self.x + K @ nu
        self.x[2] = wrap_angle(self.x[2])
        self.P = (np.eye(N) - K @ H) @ self.P
