"""The EKF-SLAM Gaussian: the state x = [X Y θ (k_L k_R k_s) | x₁ y₁ … xₙ yₙ] and its
covariance P in buffers preallocated for a number of landmarks, and the observation model
(paper Eq. 8) evaluated on it.

Pure numpy (its loops in compiled kernels, :mod:`agv_slam.kernels`, identical results); no
rclpy. :class:`agv_slam.ekf.EkfSlam` owns one :class:`EkfState` and adds the prediction,
the updates, association and the landmarks' life; every operation here keeps P exactly
symmetric and knows nothing of those.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
import numpy.typing as npt

from agv_msgs_py.geometry import wrap_angle
from agv_slam import kernels
from agv_slam.errors import SlamError
from agv_slam.motion_model import CALIBRATED_STATES, Block, CalibratedBlock, RobotBlock
from agv_slam.observation_model import MIN_RANGE_M, laser_in_map, predict_range_bearing

FloatArray = npt.NDArray[np.float64]
#: The laser mount in base_link: (x [m], y [m], yaw [rad]).
Mount = tuple[float, float, float]


class EkfState:
    """x and P of the joint robot-and-landmarks Gaussian, in buffers of ``offset`` +
    2·``capacity`` entries (grown ×2 up to ``max_count`` landmarks); ``offset`` is the first
    landmark column (3: the pose; 6: with the odometry scale factors). Entries beyond
    :attr:`dim` are zero."""

    def __init__(self, offset: int, capacity: int, max_count: int) -> None:
        self.offset = offset
        self.capacity = min(capacity, max_count)
        self.max_count = max_count
        self.n = 0  # landmarks in the state
        size = offset + 2 * self.capacity
        self.xbuf = np.zeros(size)
        self.Pbuf = np.zeros((size, size))
        self.scratch = np.empty((size, size))  # the updates' buffer: no per-update allocation

    # --- views ------------------------------------------------------------------------------
    @property
    def dim(self) -> int:
        return self.offset + 2 * self.n

    @property
    def x(self) -> FloatArray:
        """The state vector (a view)."""
        return self.xbuf[: self.dim]

    @property
    def P(self) -> FloatArray:
        """The covariance (a view)."""
        d = self.dim
        return self.Pbuf[:d, :d]

    def landmarks(self) -> FloatArray:
        """(n, 2) landmark positions (a copy)."""
        return self.xbuf[self.offset: self.dim].reshape(-1, 2).copy()

    def landmark_covariances(self) -> FloatArray:
        """(n, 2, 2) marginal covariances of the landmarks (a copy)."""
        i = self.offset + 2 * np.arange(self.n)
        P = self.Pbuf
        return np.stack([np.stack([P[i, i], P[i, i + 1]], -1),
                         np.stack([P[i + 1, i], P[i + 1, i + 1]], -1)], -2)

    # --- the state as a whole ---------------------------------------------------------------
    def clear(self) -> None:
        """No landmarks; x and P all zero."""
        d = self.dim
        self.xbuf[:d] = 0.0
        self.Pbuf[:d, :d] = 0.0
        self.n = 0

    def place_robot(self, pose: npt.ArrayLike, covariance: npt.ArrayLike, what: str) -> None:
        """Robot state := ``pose`` (yaw wrapped), its block := ``covariance`` (symmetrized),
        its cross-covariances := 0; SlamError if either is not finite."""
        p = np.asarray(pose, dtype=float).reshape(3)
        cov = np.asarray(covariance, dtype=float).reshape(3, 3)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(cov))):
            raise SlamError(f"{what} pose or covariance is not finite", pose=p.tolist())
        d = self.dim
        self.xbuf[:3] = p
        self.xbuf[2] = wrap_angle(p[2])
        self.Pbuf[:3, :d] = 0.0
        self.Pbuf[:d, :3] = 0.0
        self.Pbuf[:3, :3] = 0.5 * (cov + cov.T)

    def ensure_capacity(self, n: int) -> bool:
        """Grow the buffers (×2, at most ``max_count`` landmarks) until ``n`` landmarks fit;
        whether they grew. SlamError beyond ``max_count``."""
        if n > self.max_count:
            raise SlamError("landmark state is full", max_landmarks=self.max_count,
                            n_landmarks=n)
        grew = False
        while self.capacity < n:
            cap = min(2 * self.capacity, self.max_count)
            d = self.dim
            size = self.offset + 2 * cap
            x = np.zeros(size)
            P = np.zeros((size, size))
            x[:d] = self.xbuf[:d]
            P[:d, :d] = self.Pbuf[:d, :d]
            self.xbuf, self.Pbuf, self.capacity = x, P, cap
            self.scratch = np.empty((size, size))
            grew = True
        return grew

    def set_landmarks(self, landmarks: FloatArray, covariance: FloatArray) -> None:
        """The (n, 2) landmarks with their (2n, 2n) joint covariance (symmetrized),
        uncorrelated with the robot, in place of none (call with n = 0, capacity ensured)."""
        o, n = self.offset, landmarks.shape[0]
        d = o + 2 * n
        self.xbuf[o:d] = landmarks.reshape(-1)
        self.Pbuf[o:d, :o] = 0.0
        self.Pbuf[:o, o:d] = 0.0
        self.Pbuf[o:d, o:d] = 0.5 * (covariance + covariance.T)
        self.n = n

    def load(self, x: FloatArray, P: npt.ArrayLike) -> int:
        """x := ``x`` (``offset`` + 2n entries), P := ``P``; returns n (capacity ensured)."""
        o = self.offset
        n = (x.size - o) // 2
        if x.size != o + 2 * n or n < 0:
            raise SlamError("state size does not fit the layout", size=x.size, offset=o)
        self.ensure_capacity(n)
        d = o + 2 * n
        self.xbuf[:] = 0.0
        self.Pbuf[:] = 0.0
        self.xbuf[:d] = x
        self.Pbuf[:d, :d] = P
        self.n = n
        return n

    def append(self, k: int) -> None:
        """``k`` more landmarks with zero state and zero covariance rows and columns
        (capacity ensured)."""
        d, e = self.dim, self.offset + 2 * (self.n + k)
        self.xbuf[d:e] = 0.0
        self.Pbuf[d:e, :e] = 0.0
        self.Pbuf[:e, d:e] = 0.0
        self.n += k

    def marginalize(self, drop: Iterable[int]) -> npt.NDArray[np.intp]:
        """Delete the landmarks ``drop`` (valid indices): their rows and columns leave x and
        P (the exact Gaussian marginal), the others keep their order. Returns the indices
        (before) of the landmarks kept."""
        d, o = self.dim, self.offset
        keep_lm = np.setdiff1d(np.arange(self.n), np.fromiter(drop, dtype=np.intp))
        keep = np.concatenate([np.arange(o), (o + 2 * keep_lm[:, None] + (0, 1)).reshape(-1)])
        e = keep.size
        self.xbuf[:e] = self.xbuf[keep]
        self.xbuf[e:d] = 0.0
        P = self.Pbuf
        P[:e, :e] = P[np.ix_(keep, keep)]
        P[e:d, :d] = 0.0
        P[:e, e:d] = 0.0
        self.n = int(keep_lm.size)
        return keep_lm.astype(np.intp)

    def insert_landmark(self, point: tuple[float, float], cross: FloatArray,
                        block: FloatArray) -> int:
        """Append a landmark at map ``point`` with its (2, dim) cross-covariance with the
        state so far and its 2×2 ``block`` (symmetrized); its index (capacity ensured)."""
        d = self.dim
        P = self.Pbuf
        self.xbuf[d], self.xbuf[d + 1] = point
        P[d:d + 2, :d] = cross
        P[:d, d:d + 2] = cross.T
        P[d:d + 2, d:d + 2] = 0.5 * (block + block.T)
        self.n += 1
        return self.n - 1

    def downdate(self, Y: FloatArray) -> None:
        """``P ← P − Yᵀ Y`` for an (r × dim) ``Y``: one symmetric product (BLAS syrk, so P
        stays exactly symmetric) in the scratch buffer, no dim × dim temporary."""
        d = self.dim
        buf = self.scratch.reshape(-1)[: d * d].reshape(d, d)  # contiguous d × d
        np.dot(Y.T, Y, out=buf)
        self.Pbuf[:d, :d] -= buf

    # --- the robot block and its motion (Eq. 7) ------------------------------------------
    def plain_robot_block(self) -> RobotBlock:
        """The pose and the upper triangle of P_RR as plain floats (:data:`RobotBlock`)."""
        X, Y, th = self.xbuf[:3].tolist()
        (p00, p01, p02), (_, p11, p12), (_, _, p22) = self.Pbuf[:3, :3].tolist()
        return (X, Y, th, p00, p01, p02, p11, p12, p22)

    def robot_block(self) -> Block:
        """:meth:`plain_robot_block`, or with the odometry scale factors (offset 6) the pose,
        the scales and their 6×6 covariance (copies)."""
        if self.offset == CALIBRATED_STATES:
            return CalibratedBlock(self.xbuf[:6].copy(), self.Pbuf[:6, :6].copy())
        return self.plain_robot_block()

    def move_robot(self, b: RobotBlock, a02: float, a12: float) -> None:
        """The robot block := ``b`` (predicted), and ``P_RL ← A_x P_RL`` with ``A_x``'s
        off-diagonal ``A02``, ``A12``: rows X and Y gain A02·P_θL and A12·P_θL, mirrored to
        P_LR (the compiled kernel's one pass, or numpy's)."""
        X, Y, th, p00, p01, p02, p11, p12, p22 = b
        self.xbuf[:3] = (X, Y, th)
        P = self.Pbuf
        P[:3, :3] = ((p00, p01, p02), (p01, p11, p12), (p02, p12, p22))
        d = self.dim
        c = kernels.compiled()
        if d > 3 and c is not None:
            c.predict_rows(P, d, a02, a12)
        elif d > 3:
            row_th = P[2, 3:d]
            P[0, 3:d] += a02 * row_th
            P[1, 3:d] += a12 * row_th
            P[3:d, 0] = P[0, 3:d]
            P[3:d, 1] = P[1, 3:d]

    def move_calibrated_robot(self, b: CalibratedBlock, F: FloatArray) -> None:
        """``P_vL ← F P_vL`` (rows X, Y, θ gain the ``A_x`` and ``B`` terms of ``F``, 3 × 6;
        the scale rows are unchanged), then the 6×6 block := ``b``."""
        P = self.Pbuf
        d = self.dim
        if d > CALIBRATED_STATES:
            rows = F @ P[:6, 6:d]
            P[:3, 6:d] = rows
            P[6:d, :3] = rows.T
        self.xbuf[:6] = b.x
        P[:6, :6] = b.P

    # --- the observation model on the state (Eq. 8) --------------------------------------
    def predicted_observations(self, mount: Mount, indices: npt.ArrayLike | None = None
                               ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Predicted (range, bearing) and sparse Jacobians of landmarks (default: all) seen
        by a laser at ``mount``: ``zhat`` (k, 2), ``H_R`` (k, 2, 3) = ``[−H_L | h_θ]`` with
        ``h_θ = −H_L ∂S/∂θ − (0, 1)``, ``H_L`` (k, 2, 2). SlamError if a landmark coincides
        with the laser."""
        o = self.offset
        block = self.xbuf[o: o + 2 * self.n].reshape(-1, 2)  # a view of the landmarks
        c = kernels.compiled()
        if c is not None and indices is None:  # the whole map: one loop, its range check
            zhat, HR, HL, below = c.range_bearing(block, *laser_in_map(self.xbuf, mount))
            if not below:
                return zhat, HR, HL
        idx = np.arange(self.n) if indices is None else np.asarray(indices, dtype=int)
        lm = block if indices is None else block[idx]
        zhat, HR, HL = predict_range_bearing(self.xbuf, lm, mount)
        if np.any(zhat[:, 0] < MIN_RANGE_M):
            k = int(np.argmin(zhat[:, 0]))
            raise SlamError("landmark coincides with the laser", landmark=int(idx[k]),
                            range_m=float(zhat[k, 0]))
        return zhat, HR, HL

    def innovation_covariances(self, HR: FloatArray, HL: FloatArray,
                               noise_var: tuple[float, float],
                               indices: npt.ArrayLike | None = None) -> FloatArray:
        """S_j = H_j P H_jᵀ + R for each landmark j (default: all), R = diag(``noise_var``),
        from the sparse blocks: O(n).

        ``H_j`` has five non-zero columns (robot X, Y, θ and landmark j), so
        ``S_j = [H_R | H_L] P_jj [H_R | H_L]ᵀ + R`` with ``P_jj`` the 5×5 block of P on
        those columns — gathered for all j at once, then two stacked 2×5 products.
        """
        c = kernels.compiled()
        ix = (np.arange(self.n, dtype=np.intp) if indices is None
              else np.asarray(indices, dtype=np.intp).reshape(-1))
        if c is not None and (indices is None or not ix.size
                              or (ix.min() >= 0 and ix.max() < self.n)):
            return c.innovation_cov(self.Pbuf, np.ascontiguousarray(ix), self.offset,  # type: ignore[no-any-return]
                                    np.ascontiguousarray(HR), np.ascontiguousarray(HL),
                                    *noise_var)
        idx = np.arange(self.n) if indices is None else np.asarray(indices, dtype=int)
        k = idx.size
        cols = np.empty((k, 5), dtype=np.intp)
        cols[:, :3] = (0, 1, 2)
        cols[:, 3] = self.offset + 2 * idx
        cols[:, 4] = cols[:, 3] + 1
        Pjj = self.Pbuf[cols[:, :, None], cols[:, None, :]]  # (k, 5, 5)
        H = np.concatenate((HR, HL), axis=2)  # (k, 2, 5)
        S = H @ Pjj @ H.transpose(0, 2, 1)
        s01 = 0.5 * (S[:, 0, 1] + S[:, 1, 0])  # exactly symmetric
        S[:, 0, 1] = s01
        S[:, 1, 0] = s01
        S[:, 0, 0] += noise_var[0]
        S[:, 1, 1] += noise_var[1]
        return S


def landmark_from_observation(robot_x: FloatArray, robot_P: FloatArray, cross_rows: FloatArray,
                              z: tuple[float, float], mount: Mount,
                              noise_var: tuple[float, float]
                              ) -> tuple[tuple[float, float], FloatArray, FloatArray, FloatArray]:
    """The inverse of Eq. (8) at the estimate: a landmark's map point from one (range,
    bearing) seen by the laser at ``mount`` of the pose ``robot_x[:3]``, its (2, d)
    cross-covariance ``G_R P[:3, :d]`` (``cross_rows`` = P[:3, :d]), its 2×2 covariance
    ``G_R P_RR G_Rᵀ + G_z R G_zᵀ`` and ``G_R`` (2 × 3, the step listener's)."""
    rng, brg = z
    sx, sy, dsx, dsy, yaw = laser_in_map(robot_x, mount)
    phi = yaw + brg
    cp, sp = math.cos(phi), math.sin(phi)
    G_R = np.array([[1.0, 0.0, dsx - rng * sp], [0.0, 1.0, dsy + rng * cp]])
    G_z = np.array([[cp, -rng * sp], [sp, rng * cp]])
    cross = G_R @ cross_rows
    block = G_R @ robot_P @ G_R.T + G_z @ np.diag(noise_var) @ G_z.T
    return (sx + rng * cp, sy + rng * sp), cross, block, G_R
