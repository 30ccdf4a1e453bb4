"""Compressed EKF-SLAM (Guivant & Nebot 2001): exact, with per-scan cost bounded by the
landmarks of the active area. Numpy (its per-scan loops compiled, :mod:`agv_slam.kernels`),
no rclpy.

Composition of two plain :class:`EkfSlam` filters: the robot and the landmarks near it (A)
run in an active filter of their own, whose steps a :class:`CekfAccumulators` (its
:class:`~agv_slam.step_listener.StepListener`) turns into Φ, Ψ, θ; the full map, a second
filter, is brought up to date from them by one global update (:func:`global_update`, through
the filters' public state seam: ``load_state``, ``append_landmarks``, ``state_arrays``,
``downdate_covariance``) when the area changes. Design notes: ``docs/design.md`` (agv_slam/agv_slam/cekf.py).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from agv_slam import kernels
from agv_slam.ekf import EkfSlam, SlamError
from agv_slam.estimator_kind import MappingKind
from agv_slam.landmark_lifecycle import Counters
from agv_slam.map_file import LandmarkMap
from agv_slam.map_maintenance import ObservationReport
from agv_slam.motion_model import Block
from agv_slam.slam_config import SlamConfig

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
_PAIR = np.array((0, 1), dtype=np.intp)


def _columns(offset: int, landmarks: IntArray) -> IntArray:
    """State columns of the robot block (``offset`` of them) and of ``landmarks``."""
    lm = np.asarray(landmarks, dtype=np.intp)
    return np.concatenate((np.arange(offset, dtype=np.intp),
                           (offset + 2 * lm[:, None] + _PAIR).reshape(-1)))


class CekfAccumulators:
    """The compressed EKF's accumulators of every step of the active filter (an
    :class:`EkfSlam` over the robot and the active landmarks, whose
    :class:`~agv_slam.step_listener.StepListener` this is) since the last global update
    (dim_A0: A's dimension then).

    - ``phi`` (dim_A × dim_A0): ``P_AB = Φ P_A0B0``; predict ``Φ ← F Φ``, update
      ``Φ ← (I − K H) Φ``; a new landmark adds the rows ``G_R Φ_R``, a deleted one drops its.
    - ``psi`` (dim_A0 × dim_A0): ``P_BB = P_BB0 − P_A0B0ᵀ Ψ P_A0B0``; update
      ``Ψ += Φᵀ Hᵀ S⁻¹ H Φ``.
    - ``theta`` (dim_A0): ``X_B = X_B0 + P_A0B0ᵀ θ``; update ``θ += Φᵀ Hᵀ S⁻¹ ν``.

    With ``S = L Lᵀ`` and ``G = L⁻¹ H Φ`` (Φ before the update), ``w = L⁻¹ ν`` and
    ``Fᵀ = L⁻¹ H P`` (the filter's own whitened terms): ``Φ −= F G``, ``Ψ += Gᵀ G``,
    ``θ += Gᵀ w``. ``ids`` maps each active landmark to its index in the full map
    (−1: made since the last global update). Without B (``tracking`` False: the whole map
    is active) there is nothing to bring up to date and the products are skipped; Φ then
    only keeps its shape.
    """

    def __init__(self, landmark_offset: int) -> None:
        #: the active filter's first landmark column (its robot block's size)
        self.offset = landmark_offset
        self.ids: list[int] = []
        self.tracking = True
        self.phi = np.eye(landmark_offset)
        self.psi = np.zeros((landmark_offset, landmark_offset))
        self.theta = np.zeros(landmark_offset)

    @property
    def dim(self) -> int:
        """dim_A: the active filter's state dimension."""
        return self.offset + 2 * len(self.ids)

    def load(self, ids: Iterable[int], tracking: bool) -> None:
        """The active filter now holds the robot and the landmarks ``ids`` of the full map;
        restart (kept only with ``tracking``: the full map has landmarks in B)."""
        self.ids = [int(i) for i in ids]
        self.tracking = tracking
        self.restart()

    def restart(self) -> None:
        """Φ = I, Ψ = 0, θ = 0: the current state is the new A0."""
        d = self.dim
        self.phi = np.eye(d)
        self.psi = np.zeros((d, d))
        self.theta = np.zeros(d)

    # --- the StepListener -----------------------------------------------------------------
    def predicted_pose(self, a02: float, a12: float) -> None:
        if not self.tracking:
            return
        self.phi[0] += a02 * self.phi[2]
        self.phi[1] += a12 * self.phi[2]

    def predicted_calibrated(self, F: FloatArray) -> None:
        if not self.tracking:
            return
        self.phi[:3] = F @ self.phi[:6]

    def updated(self, cols: IntArray, H: FloatArray, HP: FloatArray, Linv: FloatArray,
                w: FloatArray, Ft: FloatArray) -> None:
        if not self.tracking:
            return
        G = Linv @ (H @ self.phi[cols])
        self.phi -= Ft.T @ G
        self.psi += np.dot(G.T, G)
        self.theta += G.T @ w

    def landmark_added(self, G_R: FloatArray) -> None:
        self.phi = np.vstack((self.phi, G_R @ self.phi[:3]))
        self.ids.append(-1)

    def landmarks_removed(self, drop: list[int]) -> None:
        gone = (self.offset + 2 * np.asarray(drop, dtype=np.intp)[:, None] + _PAIR).reshape(-1)
        self.phi = np.delete(self.phi, gone, axis=0)
        dropped = set(drop)
        self.ids = [i for k, i in enumerate(self.ids) if k not in dropped]


def _counters(ekf: EkfSlam) -> Counters:
    """Copies of the existence records of all of ``ekf``'s landmarks."""
    return ekf.life.counters(np.arange(ekf.n_landmarks))


def _take_memory(dst: EkfSlam, src: EkfSlam) -> None:
    """``dst`` takes copies of ``src``'s tentative landmarks and clutter places."""
    dst.life.tentatives = copy.deepcopy(src.life.tentatives)
    dst.life.places = src.place_memory()


def global_update(full: EkfSlam, active: EkfSlam, acc: CekfAccumulators, a0_ids: IntArray,
                  P_A0B: FloatArray) -> None:
    """Bring the full map ``full`` up to date from the ``active`` filter, whose accumulators
    ``acc`` run since the robot and the landmarks ``a0_ids`` were A; apply its deletions
    and append its new landmarks (in their order); ``acc.ids`` become full-map indices.
    ``P_A0B``: the rows A0, columns B (all landmarks not in ``a0_ids``) of P.

    ``X_B += P_A0Bᵀ θ``, ``P_BB −= (Cᵀ P_A0B)ᵀ (Cᵀ P_A0B)`` with ``Ψ = C Cᵀ`` (one
    symmetric product over P), ``P_AB = Φ P_A0B``, ``P_AA`` and ``X_A`` copied:
    O(dim_A0 · dim²), independent of the number of steps accumulated. Through
    :meth:`EkfSlam.state_arrays` (P kept exactly symmetric, the heading A's),
    :meth:`EkfSlam.downdate_covariance`, :meth:`EkfSlam.marginalize_landmarks` and
    :meth:`EkfSlam.append_landmarks`.
    """
    o, d, n = full.landmark_offset, full.dim, full.n_landmarks
    x, P = full.state_arrays()
    ids = np.asarray(acc.ids, dtype=np.intp)
    old = np.flatnonzero(ids >= 0)  # active landmarks already in the full map
    new = np.flatnonzero(ids < 0)
    gone = np.setdiff1d(a0_ids, ids[old])  # deleted by the active filter
    max_count = full.config.landmarks.max_count
    if n - gone.size + new.size > max_count:  # before anything changes
        raise SlamError("landmark state is full", max_landmarks=max_count,
                        new_landmarks=int(new.size))
    in_b = np.ones(n, dtype=bool)
    in_b[a0_ids] = False
    b_ids = np.flatnonzero(in_b)
    b_cols = (o + 2 * b_ids[:, None] + _PAIR).reshape(-1)
    P_AB = acc.phi @ P_A0B  # (dim_A, dim_B): the current A rows
    x[b_cols] += acc.theta @ P_A0B
    evals, evecs = np.linalg.eigh(0.5 * (acc.psi + acc.psi.T))
    pos = evals > 0.0
    if np.any(pos) and b_cols.size:
        Ct = (evecs[:, pos] * np.sqrt(evals[pos])).T  # Ψ = C Cᵀ, Ct = Cᵀ
        Y = np.zeros((Ct.shape[0], d))
        Y[:, b_cols] = Ct @ P_A0B  # zero on the A columns: only P_BB changes
        full.downdate_covariance(Y)  # syrk: exactly symmetric
    xa, Pa = active.x, active.P
    cnt = _counters(active)
    a_rows = _columns(o, old)
    a_cols = _columns(o, ids[old])
    x[a_cols] = xa[a_rows]
    P[np.ix_(a_cols, a_cols)] = Pa[np.ix_(a_rows, a_rows)]
    P[np.ix_(a_cols, b_cols)] = P_AB[a_rows]
    P[np.ix_(b_cols, a_cols)] = P_AB[a_rows].T
    full.life.set_counters(ids[old], tuple(c[old] for c in cnt))
    if gone.size:
        remap = np.full(n, -1, dtype=np.intp)
        keep_lm = np.setdiff1d(np.arange(n), gone)
        remap[keep_lm] = np.arange(keep_lm.size)
        full.marginalize_landmarks(gone.tolist())
        ids = ids.copy()
        ids[old] = remap[ids[old]]
        b_ids = remap[b_ids]
        b_cols = (o + 2 * b_ids[:, None] + _PAIR).reshape(-1)
        a_cols = _columns(o, ids[old])
    if new.size:
        ids[new] = full.append_landmarks(int(new.size))
        x, P = full.state_arrays()
        n_rows = (o + 2 * new[:, None] + _PAIR).reshape(-1)
        n_cols = (o + 2 * ids[new][:, None] + _PAIR).reshape(-1)
        x[n_cols] = xa[n_rows]
        P[np.ix_(n_cols, a_cols)] = Pa[np.ix_(n_rows, a_rows)]
        P[np.ix_(a_cols, n_cols)] = Pa[np.ix_(a_rows, n_rows)]
        P[np.ix_(n_cols, n_cols)] = Pa[np.ix_(n_rows, n_rows)]
        P[np.ix_(n_cols, b_cols)] = P_AB[n_rows]
        P[np.ix_(b_cols, n_cols)] = P_AB[n_rows].T
        full.life.set_counters(ids[new], tuple(c[new] for c in cnt))
    acc.ids = ids.tolist()
    full.life.tentatives = active.life.tentatives
    full.life.places = active.place_memory()


@dataclass(frozen=True)
class AreaConfig:
    """The active area of a :class:`CompressedEkf`.

    A holds the landmarks within ``active_radius_m`` of the robot at the last switch; the
    filter switches (global update, new area around the robot) when the robot is farther
    than ``switch_distance_m`` from that centre, or a landmark of B (at its estimate of the
    last global update) is within ``reach_m`` of the robot (association could need it).
    ``active_radius_m`` ≥ ``reach_m`` + ``switch_distance_m`` makes the second rule a
    safety net: B starts beyond reach for the whole area.
    """

    reach_m: float = 9.0  # the detector's range (8 m) plus a margin for estimate errors
    switch_distance_m: float = 3.0
    active_radius_m: float = 12.0

    def __post_init__(self) -> None:
        if not (self.reach_m > 0.0 and self.switch_distance_m > 0.0
                and self.active_radius_m >= self.reach_m):
            raise SlamError("active area needs reach > 0, switch distance > 0, "
                            "radius >= reach", reach_m=self.reach_m,
                            switch_distance_m=self.switch_distance_m,
                            active_radius_m=self.active_radius_m)


class CompressedEkf(MappingKind):
    """EKF-SLAM as a compressed filter: every step on the active filter (an
    :class:`EkfSlam` over robot + A, its steps followed by :class:`CekfAccumulators`), the
    full map (a plain :class:`EkfSlam`) brought up to date by :meth:`global_update` — on a
    switch of the active area and before every full-state read (:meth:`full`).

    :meth:`observe` associates against A only; its report's landmark indices are the
    active filter's (:attr:`active_ids` maps them to the full map after a global update).
    """

    def __init__(self, config: SlamConfig, area: AreaConfig | None = None) -> None:
        self.area = area or AreaConfig()
        self._map = EkfSlam(config)
        self._acc = CekfAccumulators(self._map.landmark_offset)
        self._active = EkfSlam(config, self._acc)
        self._a0 = np.zeros(0, dtype=np.intp)  # full-map landmarks of A0
        self._centre = np.zeros(2)
        self._b_ids = np.zeros(0, dtype=np.intp)  # B, its columns, P_A0B, positions:
        self._b_cols = np.zeros(0, dtype=np.intp)  # as of the last global update
        self._P_A0B = np.zeros((0, 0))
        self._b_xy = np.zeros((0, 2))
        self._dirty = False
        self.global_updates = 0
        self.switches = 0
        self._partition()

    @classmethod
    def from_filter(cls, ekf: EkfSlam, area: AreaConfig | None = None) -> CompressedEkf:
        """A compressed filter with the state of ``ekf`` (copied)."""
        c = cls(ekf.config, area)
        c._map.load_state(ekf.x, ekf.P, _counters(ekf))
        _take_memory(c._map, ekf)
        _take_memory(c._active, ekf)  # the active filter keeps them: they are where the robot is
        c._partition()
        return c

    # --- state access --------------------------------------------------------------------
    @property
    def config(self) -> SlamConfig:
        return self._map.config

    @property
    def active(self) -> EkfSlam:
        """The filter of the robot and A (steps go through :meth:`predict`, :meth:`observe`;
        a step made on it directly is recorded too)."""
        return self._active

    @property
    def accumulators(self) -> CekfAccumulators:
        """Φ, Ψ, θ and the full-map ids of the active filter since the last global update."""
        return self._acc

    @property
    def active_ids(self) -> list[int]:
        """Full-map index of each active landmark (−1: new since the last global update)."""
        return list(self._acc.ids)

    @property
    def n_landmarks(self) -> int:
        return self._map.n_landmarks - self._a0.size + self._active.n_landmarks

    # --- the Estimator interface (agv_slam.estimator; its kind: MappingKind) ---------------
    def map_snapshot(self, stamp_ns: int, pose: FloatArray | None) -> LandmarkMap:
        """The full map (a global update if needed), as :meth:`EkfSlam.map_snapshot`."""
        return self.full().map_snapshot(stamp_ns, pose)

    def load_map(self, landmark_map: LandmarkMap) -> None:
        self.set_map(landmark_map.landmarks, landmark_map.covariance)

    def set_pose(self, pose: npt.ArrayLike, covariance: npt.ArrayLike) -> bool:
        return False

    def pose(self) -> FloatArray:
        """Robot pose (exact: the robot is in A)."""
        return self._active.pose()

    def pose_covariance(self) -> FloatArray:
        return self._active.pose_covariance()

    def full(self) -> EkfSlam:
        """The full filter, brought up to date (a global update if anything changed since
        the last one). Read it; change it only through this object."""
        if self._dirty:
            self.global_update()
        return self._map

    @property
    def x(self) -> FloatArray:
        return self.full().x

    @property
    def landmark_offset(self) -> int:
        return self._map.landmark_offset

    def landmarks(self) -> FloatArray:
        """(n, 2) landmark positions in the full map's order, without a global update:
        A from the active filter, B as ``X_B0 + P_A0Bᵀ θ`` (O(dim_A0 · dim_B))."""
        if not self._dirty:
            return self._map.landmarks()
        acc = self._acc
        x_b = (self._map.x[self._b_cols] + acc.theta @ self._P_A0B).reshape(-1, 2)
        ids = np.asarray(acc.ids, dtype=np.intp)
        old = ids >= 0
        surv = np.union1d(self._b_ids, ids[old])  # full-map landmarks still there, in order
        lms_a = self._active.landmarks()
        out = np.empty((surv.size + int(np.count_nonzero(~old)), 2))
        out[np.searchsorted(surv, self._b_ids)] = x_b
        out[np.searchsorted(surv, ids[old])] = lms_a[old]
        out[surv.size:] = lms_a[~old]
        return out

    def landmark_covariances(self) -> FloatArray:
        """(n, 2, 2) marginal covariances (a global update if needed)."""
        return self.full().landmark_covariances()

    def odometry_scales(self) -> FloatArray | None:
        return self._active.odometry_scales()

    def odometry_scale_sigmas(self) -> FloatArray | None:
        return self._active.odometry_scale_sigmas()

    def robot_block(self) -> Block:
        return self._active.robot_block()

    def predict_block(self, b: Block, d_phi_r: float, d_phi_l: float) -> Block:
        return self._active.predict_block(b, d_phi_r, d_phi_l)

    def set_config(self, config: SlamConfig) -> None:
        """:meth:`EkfSlam.set_config` of both filters (the area is fixed at construction)."""
        self._map.set_config(config)
        self._active.set_config(self._active_config(config, self._b_ids.size))

    def reset(self, pose: npt.ArrayLike | None = None,
              covariance: npt.ArrayLike | None = None) -> None:
        """:meth:`EkfSlam.reset`: empty map, robot at ``pose``."""
        self._map.reset(pose, covariance)
        self._active.reset(pose, covariance)
        self._dirty = False
        self._partition()

    def reseat_robot(self, pose: npt.ArrayLike, covariance: npt.ArrayLike) -> None:
        """:meth:`EkfSlam.reseat_robot` (after a global update), then a new area around
        the re-seated robot."""
        if self._dirty:
            self.global_update()
        self._map.reseat_robot(pose, covariance)
        self.switch()

    def set_map(self, landmarks: npt.ArrayLike, covariance: npt.ArrayLike) -> None:
        """:meth:`EkfSlam.set_map` (the robot kept, the area chosen anew)."""
        if self._dirty:
            self.global_update()
        self._map.set_map(landmarks, covariance)
        self._partition()

    @property
    def P(self) -> FloatArray:
        return self.full().P

    # --- the area --------------------------------------------------------------------------
    def global_update(self) -> None:
        """Apply Φ, Ψ, θ (and the active filter's new and deleted landmarks) to the full
        map (:func:`global_update`); the accumulators restart with A unchanged."""
        global_update(self._map, self._active, self._acc, self._a0, self._P_A0B)
        self._a0 = np.asarray(self._acc.ids, dtype=np.intp)
        self._acc.restart()
        self._refresh_b()
        self._dirty = False
        self.global_updates += 1

    def _partition(self) -> None:
        """A = the landmarks within ``active_radius_m`` of the robot (full map current)."""
        m = self._map
        lms = m.landmarks()
        centre = m.x[:2].copy()
        r = self.area.active_radius_m
        d2 = np.einsum("nc,nc->n", lms - centre, lms - centre)
        sel = np.flatnonzero(d2 <= r * r).astype(np.intp)
        cols = _columns(m.landmark_offset, sel)
        self._active.set_config(self._active_config(m.config, m.n_landmarks - sel.size))
        self._active.load_state(m.x[cols], m.P[np.ix_(cols, cols)], m.life.counters(sel))
        self._acc.load(sel.tolist(), tracking=sel.size < m.n_landmarks)
        self._a0 = sel
        self._centre = centre
        self._refresh_b()

    def _refresh_b(self) -> None:
        """B's landmarks, columns, P_A0B and positions (the full map current)."""
        m = self._map
        o = m.landmark_offset
        in_b = np.ones(m.n_landmarks, dtype=bool)
        in_b[self._a0] = False
        self._b_ids = np.flatnonzero(in_b).astype(np.intp)
        self._b_cols = (o + 2 * self._b_ids[:, None] + _PAIR).reshape(-1)
        self._P_A0B = m.P[np.ix_(_columns(o, self._a0), self._b_cols)]
        self._b_xy = m.x[self._b_cols].reshape(-1, 2).copy()

    @staticmethod
    def _active_config(cfg: SlamConfig, n_b: int) -> SlamConfig:
        """The active filter's configuration: it may add what the full map has room for."""
        room = max(cfg.landmarks.max_count - n_b, 1)
        return replace(cfg, landmarks=replace(
            cfg.landmarks, max_count=room, initial_capacity=min(cfg.landmarks.initial_capacity, room)))

    def switch(self) -> None:
        """Global update, then a new active area around the robot."""
        if self._dirty:
            self.global_update()
        self._partition()
        self.switches += 1

    def needs_switch(self) -> bool:
        """The robot left the area (``switch_distance_m`` from its centre) or a landmark
        of B is within ``reach_m`` of it (at B's estimate of the last global update)."""
        xy = self._active.x[:2]
        a = self.area
        if math.hypot(float(xy[0] - self._centre[0]),
                      float(xy[1] - self._centre[1])) > a.switch_distance_m:
            return True
        if not self._b_xy.shape[0]:
            return False
        kc = kernels.compiled()
        if kc is not None:  # the nearest of B in one loop, the same d²
            return bool(kc.min_dist2(self._b_xy, float(xy[0]), float(xy[1]))
                        <= a.reach_m * a.reach_m)
        dv = self._b_xy - xy
        return bool(np.min(np.einsum("nc,nc->n", dv, dv)) <= a.reach_m * a.reach_m)

    # --- steps -------------------------------------------------------------------------------
    def predict(self, d_phi_r: float, d_phi_l: float) -> None:
        """:meth:`EkfSlam.predict` on the robot and A: O(dim_A)."""
        self._active.predict(d_phi_r, d_phi_l)
        self._dirty = True

    def observe(self, z: npt.ArrayLike, stamp_s: float, allow_new: bool = True
                ) -> ObservationReport:
        """Switch if :meth:`needs_switch`, then :meth:`EkfSlam.observe` on the robot and A
        (association against A only): O(dim_A²) per scan, independent of B."""
        if self.needs_switch():
            self.switch()
        self._dirty = True
        return self._active.observe(z, stamp_s, allow_new)

    def update_batch(self, landmarks: npt.ArrayLike, z: npt.ArrayLike,
                     joint_probability: float | None = None
                     ) -> tuple[tuple[int, ...], tuple[float, ...]]:
        """:meth:`EkfSlam.update_batch` with full-map landmark indices; a landmark not in A
        forces a switch (still not in A then: an error)."""
        js = np.asarray(landmarks, dtype=np.intp).reshape(-1)
        local = self._local(js)
        if local is None:
            self.switch()
            local = self._local(js)
            if local is None:
                raise SlamError("landmarks out of the active area", landmarks=js.tolist(),
                                active_radius_m=self.area.active_radius_m)
        self._dirty = True
        return self._active.update_batch(local, z, joint_probability)

    def _local(self, js: IntArray) -> IntArray | None:
        pos = {j: k for k, j in enumerate(self._acc.ids) if j >= 0}
        if not all(int(j) in pos for j in js):
            return None
        return np.array([pos[int(j)] for j in js], dtype=np.intp)
