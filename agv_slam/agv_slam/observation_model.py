"""The observation model of the paper's EKF (Eq. 8): range and bearing of point landmarks
seen by the laser, and its Jacobians.

The laser sits at ``mount = (x, y, yaw)`` in base_link; a landmark ``L`` at ``(l_x, l_y)``
in the map is seen from the laser's position ``S(X, Y, θ)`` at
``r = |L − S|``, ``b = atan2(L_y − S_y, L_x − S_x) − θ − yaw``. Numpy (the loops over
landmarks and detections also compiled, :mod:`agv_slam.kernels`: identical results), one
implementation for every estimator (the EKF, the compressed EKF, the localizer) and the
global relocalization. Derivation: ``docs/design.md`` (## Estimation).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from agv_msgs_py.geometry import wrap_angles
from agv_slam import kernels
from agv_slam.errors import SlamError

FloatArray = npt.NDArray[np.float64]

#: Shortest range at which a detection or a predicted landmark is observable [m]: nearer,
#: the bearing is undefined (a detection is refused; a landmark predicted there is an error
#: of the estimate, the Jacobians are singular).
MIN_RANGE_M = 1e-3


def range_bearing_from_points(points_xy: npt.ArrayLike) -> FloatArray:
    """(N, 2) laser-frame points → (N, 2) (range [m], bearing [rad])."""
    p = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    return np.column_stack([np.hypot(p[:, 0], p[:, 1]), np.arctan2(p[:, 1], p[:, 0])])


def valid_detections(z: npt.ArrayLike) -> tuple[FloatArray, int]:
    """The observable (range, bearing) rows of ``z`` (finite, range ≥ :data:`MIN_RANGE_M`),
    bearings wrapped to (−π, π], as a new (m, 2) array; and how many rows were refused."""
    zz = np.asarray(z, dtype=float).reshape(-1, 2)
    c = kernels.compiled()
    if c is not None:
        out_c, refused = c.valid_detections(np.ascontiguousarray(zz))
        return out_c, int(refused)
    valid = np.all(np.isfinite(zz), axis=1) & (zz[:, 0] >= MIN_RANGE_M)
    out = zz[valid]  # boolean indexing: a copy
    out[:, 1] = wrap_angles(out[:, 1])
    return out, int(valid.size - np.count_nonzero(valid))


def laser_in_map(pose: FloatArray | tuple[float, float, float],
                 mount: tuple[float, float, float]
                 ) -> tuple[float, float, float, float, float]:
    """The laser's position ``(S_x, S_y)`` in the map for the robot ``pose`` (X, Y, θ),
    ``∂S/∂θ`` and the laser's yaw in the map."""
    X, Y, th = float(pose[0]), float(pose[1]), float(pose[2])
    mx, my, myaw = mount
    ct, st = math.cos(th), math.sin(th)
    return (X + ct * mx - st * my, Y + st * mx + ct * my,
            -(st * mx + ct * my), ct * mx - st * my, th + myaw)


def predict_range_bearing(pose: FloatArray | tuple[float, float, float], landmarks: FloatArray,
                          mount: tuple[float, float, float]
                          ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Eq. (8): predicted (range, bearing) of (k, 2) map ``landmarks`` from the robot
    ``pose``, and the Jacobians ``H_R`` (k, 2, 3) w.r.t. the pose and ``H_L`` (k, 2, 2)
    w.r.t. the landmark.

    ``H_R = [−H_L | h_θ]`` with ``h_θ = −H_L ∂S/∂θ − (0, 1)``. The ranges are returned as
    they are; the Jacobians of a landmark nearer than :data:`MIN_RANGE_M` are those at
    that range (callers that need an observable landmark check ``zhat[:, 0]``).
    """
    sx, sy, dsx, dsy, yaw = laser_in_map(pose, mount)
    c = kernels.compiled()
    if c is not None:
        zc, HRc, HLc, _below = c.range_bearing(np.ascontiguousarray(landmarks, dtype=float),
                                               sx, sy, dsx, dsy, yaw)
        return zc, HRc, HLc
    dx, dy = landmarks[:, 0] - sx, landmarks[:, 1] - sy
    q = dx * dx + dy * dy
    rng = np.sqrt(q)
    k = landmarks.shape[0]
    zhat = np.empty((k, 2))
    zhat[:, 0] = rng
    zhat[:, 1] = wrap_angles(np.arctan2(dy, dx) - yaw)
    if k and float(q.min()) < MIN_RANGE_M * MIN_RANGE_M:  # the Jacobians at the bound
        q = np.maximum(q, MIN_RANGE_M * MIN_RANGE_M)
        rng = np.sqrt(q)
    HL = np.empty((k, 2, 2))
    HL[:, 0, 0], HL[:, 0, 1] = dx / rng, dy / rng
    HL[:, 1, 0], HL[:, 1, 1] = -dy / q, dx / q
    HR = np.empty((k, 2, 3))
    HR[:, :, :2] = -HL
    # d = L − S, ∂d/∂θ = −∂S/∂θ; the bearing also loses θ directly.
    HR[:, :, 2] = -(HL[:, :, 0] * dsx + HL[:, :, 1] * dsy)
    HR[:, 1, 2] -= 1.0
    return zhat, HR, HL


def detections_to_map(pose: FloatArray | tuple[float, float, float], z: FloatArray, mount: tuple[float, float, float]
                      ) -> FloatArray:
    """The inverse of Eq. (8): (k, 2) (range, bearing) → (k, 2) map points from ``pose``."""
    sx, sy, _, _, yaw = laser_in_map(pose, mount)
    phi = yaw + z[:, 1]
    return np.column_stack([sx + z[:, 0] * np.cos(phi), sy + z[:, 0] * np.sin(phi)])


def finite_observation(z: npt.ArrayLike, landmark: int) -> tuple[float, float]:
    """One (range [m], bearing [rad]) as two floats; :class:`SlamError` (naming
    ``landmark``) if either is not finite."""
    if isinstance(z, np.ndarray) and z.shape == (2,):
        z_r, z_b = z.tolist()
    else:
        z_r, z_b = np.asarray(z, dtype=float).reshape(2).tolist()
    if not (math.isfinite(z_r) and math.isfinite(z_b)):
        raise SlamError("non-finite observation", landmark=landmark, z=(z_r, z_b))
    return z_r, z_b
