"""Accuracy metrics of a run: pure numpy, no rclpy (used by report.py, tested on synthetic data).

Design notes: ``docs/design.md`` (metrics.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agv_msgs_py.geometry import wrap_angles

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


class MetricsError(ValueError):
    """Inputs cannot give a metric (shapes, unsorted times ...)."""


def _times(t: npt.ArrayLike, what: str) -> FloatArray:
    arr = np.asarray(t, dtype=float).reshape(-1)
    if arr.size > 1 and np.any(np.diff(arr) < 0.0):
        raise MetricsError(f"{what}: stamps must be non-decreasing")
    return arr


def _poses(p: npt.ArrayLike, n: int, what: str) -> FloatArray:
    arr = np.asarray(p, dtype=float).reshape(-1, 3) if np.size(p) else np.zeros((0, 3))
    if arr.shape[0] != n:
        raise MetricsError(f"{what}: {arr.shape[0]} poses for {n} stamps")
    return arr


def interpolate_poses(t_query: npt.ArrayLike, t: npt.ArrayLike, poses: npt.ArrayLike) -> FloatArray:
    """Poses at ``t_query``: linear in x, y and the unwrapped yaw; NaN outside [t[0], t[-1]]."""
    tq = np.asarray(t_query, dtype=float).reshape(-1)
    ts = _times(t, "interpolate_poses")
    ps = _poses(poses, ts.size, "interpolate_poses")
    out = np.full((tq.size, 3), np.nan)
    if ts.size == 0:
        return out
    inside = (tq >= ts[0]) & (tq <= ts[-1])
    yaw = np.unwrap(ps[:, 2])
    for i, col in enumerate((ps[:, 0], ps[:, 1], yaw)):
        out[inside, i] = np.interp(tq[inside], ts, col)
    out[inside, 2] = wrap_angles(out[inside, 2])
    return out


def rmse(values: npt.ArrayLike) -> float:
    """Root mean square of the finite values (NaN when there are none)."""
    v = np.asarray(values, dtype=float).reshape(-1)
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v * v))) if v.size else math.nan


def finite_max(values: npt.ArrayLike) -> float:
    """Largest finite absolute value (NaN when there are none)."""
    v = np.abs(np.asarray(values, dtype=float).reshape(-1))
    v = v[np.isfinite(v)]
    return float(v.max()) if v.size else math.nan


@dataclass(frozen=True)
class PoseErrorSeries:
    """Errors of estimated/reference poses against truth at the estimate's stamps."""

    t: FloatArray  # [s]
    position_m: FloatArray  # |p − p_true| [m]
    yaw_rad: FloatArray  # wrap_angles(yaw − yaw_true) [rad]

    def summary(self) -> dict[str, float | int]:
        return {
            "rmse_m": rmse(self.position_m),
            "max_m": finite_max(self.position_m),
            "yaw_rmse_rad": rmse(self.yaw_rad),
            "samples": int(np.isfinite(self.position_m).sum()),
        }


def pose_errors_vs_truth(t_est: npt.ArrayLike, est: npt.ArrayLike, t_true: npt.ArrayLike,
                         true: npt.ArrayLike) -> PoseErrorSeries:
    """Errors of ``est`` at its stamps against ``true`` interpolated there (NaN outside)."""
    te = _times(t_est, "estimate")
    pe = _poses(est, te.size, "estimate")
    truth = interpolate_poses(te, t_true, true)
    pos = np.hypot(pe[:, 0] - truth[:, 0], pe[:, 1] - truth[:, 1])
    yaw = wrap_angles(pe[:, 2] - truth[:, 2])
    return PoseErrorSeries(te, pos, yaw)


def tracking_errors(t_ref: npt.ArrayLike, ref: npt.ArrayLike, t_true: npt.ArrayLike,
                    true: npt.ArrayLike, skip_s: float = 5.0,
                    t_start: float | None = None) -> PoseErrorSeries:
    """True pose vs reference at the reference stamps from ``t_start + skip_s`` on.

    ``t_start`` defaults to the first reference stamp (the start of the trajectory).
    """
    tr = _times(t_ref, "reference")
    pr = _poses(ref, tr.size, "reference")
    if tr.size == 0:
        return PoseErrorSeries(tr, np.zeros(0), np.zeros(0))
    t0 = float(tr[0]) if t_start is None else float(t_start)
    keep = tr >= t0 + skip_s
    return pose_errors_vs_truth(tr[keep], pr[keep], t_true, true)


@dataclass(frozen=True)
class LandmarkMatch:
    """One-to-one nearest-neighbour matching of estimated landmarks to world rods."""

    rod_of_estimate: npt.NDArray[np.int64]  # rod index per estimate, −1 = nothing within gate
    estimate_of_rod: npt.NDArray[np.int64]  # the closest estimate per rod, −1 = unmapped
    errors_m: FloatArray  # per rod: distance to its matched estimate (NaN if unmapped)
    duplicates: int  # estimates matched to a rod that already has a closer estimate
    spurious: int  # estimates with no rod within the gate

    @property
    def mapped(self) -> BoolArray:
        return self.estimate_of_rod >= 0

    @property
    def duplicate_rods(self) -> npt.NDArray[np.int64]:
        """Rods claimed by more than one estimate."""
        r = self.rod_of_estimate[self.rod_of_estimate >= 0]
        ids, counts = np.unique(r, return_counts=True)
        return ids[counts > 1]


def match_landmarks(estimates: npt.ArrayLike, rods: npt.ArrayLike,
                    gate_m: float = 0.5) -> LandmarkMatch:
    """Assign every estimate to its nearest rod within ``gate_m``; the closest one per rod counts."""
    est = np.asarray(estimates, dtype=float).reshape(-1, 2)
    rod = np.asarray(rods, dtype=float).reshape(-1, 2)
    n_e, n_r = est.shape[0], rod.shape[0]
    rod_of_est = np.full(n_e, -1, dtype=np.int64)
    est_of_rod = np.full(n_r, -1, dtype=np.int64)
    errors = np.full(n_r, np.nan)
    if n_e and n_r:
        d = np.linalg.norm(est[:, None, :] - rod[None, :, :], axis=2)
        nearest = np.argmin(d, axis=1)
        ok = d[np.arange(n_e), nearest] <= gate_m
        rod_of_est[ok] = nearest[ok]
        for j in range(n_r):
            mine = np.flatnonzero(rod_of_est == j)
            if mine.size:
                best = mine[np.argmin(d[mine, j])]
                est_of_rod[j] = best
                errors[j] = d[best, j]
    matched = int((rod_of_est >= 0).sum())
    return LandmarkMatch(rod_of_est, est_of_rod, errors,
                         duplicates=matched - int((est_of_rod >= 0).sum()),
                         spurious=n_e - matched)


@dataclass(frozen=True)
class Se2Alignment:
    """Rigid planar transform ``y ≈ R(yaw)·x + t`` (Umeyama 1991 without scale)."""

    yaw_rad: float
    translation: FloatArray  # (2,) [m]

    @property
    def rotation(self) -> FloatArray:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return np.array([[c, -s], [s, c]])

    def apply(self, points: npt.ArrayLike) -> FloatArray:
        """(N, 2) points moved by the transform."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        return p @ self.rotation.T + self.translation

    def apply_poses(self, poses: npt.ArrayLike) -> FloatArray:
        """(N, 3) poses moved by the transform (yaw rotated and wrapped)."""
        p = np.asarray(poses, dtype=float).reshape(-1, 3)
        return np.column_stack([self.apply(p[:, :2]), wrap_angles(p[:, 2] + self.yaw_rad)])


def umeyama_se2(source: npt.ArrayLike, target: npt.ArrayLike) -> Se2Alignment:
    """The rotation and translation minimizing ``Σ |R·source_i + t − target_i|²``.

    Umeyama (1991), Eq. (40)-(42) without scale, in 2-D: with centred points a_i, b_i
    and ``Σ = (1/n) Σ b_i a_iᵀ``, the proper rotation maximizing ``tr(R Σᵀ)`` has
    ``yaw = atan2(Σ₁₀ − Σ₀₁, Σ₀₀ + Σ₁₁)`` (the SVD with the det-sign correction reduces
    to this), and ``t = μ_b − R μ_a``. What ``evo_ape --align`` computes for planar data
    (its 3-D rotation restricted to rotations about z).
    """
    a = np.asarray(source, dtype=float).reshape(-1, 2)
    b = np.asarray(target, dtype=float).reshape(-1, 2)
    if a.shape != b.shape:
        raise MetricsError(f"umeyama_se2: {a.shape[0]} source points for {b.shape[0]} targets")
    ok = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    a, b = a[ok], b[ok]
    if a.shape[0] < 2:
        raise MetricsError("umeyama_se2: fewer than two finite point pairs")
    mu_a, mu_b = a.mean(axis=0), b.mean(axis=0)
    ac, bc = a - mu_a, b - mu_b
    sigma = bc.T @ ac / a.shape[0]
    yaw = math.atan2(sigma[1, 0] - sigma[0, 1], sigma[0, 0] + sigma[1, 1])
    al = Se2Alignment(yaw, np.zeros(2))
    return Se2Alignment(yaw, mu_b - al.apply(mu_a)[0])


@dataclass(frozen=True)
class AlignedTrajectoryError:
    """Absolute trajectory error after an SE(2) alignment of the estimate onto the truth."""

    alignment: Se2Alignment  # estimate (map) frame -> truth frame
    position_m: FloatArray  # per pose |R p + t − p_true| [m]
    yaw_rad: FloatArray  # wrap_angles(yaw + ψ − yaw_true) [rad]

    @property
    def ate_m(self) -> float:
        """RMS of the position errors (``evo_ape --align`` APE translation RMSE)."""
        return rmse(self.position_m)


def aligned_trajectory_error(t_est: npt.ArrayLike, est: npt.ArrayLike, t_true: npt.ArrayLike,
                             true: npt.ArrayLike) -> AlignedTrajectoryError:
    """ATE of ``est`` against ``true`` interpolated at the estimate's stamps (outside the
    truth's span ignored), after :func:`umeyama_se2` on the positions."""
    te = _times(t_est, "estimate")
    pe = _poses(est, te.size, "estimate")
    truth = interpolate_poses(te, t_true, true)
    ok = np.all(np.isfinite(truth), axis=1) & np.all(np.isfinite(pe), axis=1)
    al = umeyama_se2(pe[ok, :2], truth[ok, :2])
    moved = al.apply_poses(pe[ok])
    return AlignedTrajectoryError(al, np.hypot(*(moved[:, :2] - truth[ok, :2]).T),
                                  wrap_angles(moved[:, 2] - truth[ok, 2]))


@dataclass(frozen=True)
class AlignedLandmarkError:
    """A map against true landmark positions, both in the truth frame."""

    errors_m: FloatArray  # per true landmark: distance to its nearest map landmark [m]
    nearest: npt.NDArray[np.int64]  # per true landmark: index of that map landmark
    spurious: int  # map landmarks with no true landmark within the gate

    @property
    def rmse_m(self) -> float:
        return rmse(self.errors_m)


def nearest_landmark_errors(map_xy: npt.ArrayLike, true_xy: npt.ArrayLike,
                            gate_m: float = 0.5) -> AlignedLandmarkError:
    """Each true landmark matched to its nearest map landmark (one map landmark may
    serve several); map landmarks farther than ``gate_m`` from every true one are spurious."""
    m = np.asarray(map_xy, dtype=float).reshape(-1, 2)
    g = np.asarray(true_xy, dtype=float).reshape(-1, 2)
    if m.shape[0] == 0:
        return AlignedLandmarkError(np.full(g.shape[0], np.nan),
                                    np.full(g.shape[0], -1, dtype=np.int64), 0)
    d = np.linalg.norm(g[:, None, :] - m[None, :, :], axis=2)  # (true, map)
    nearest = np.argmin(d, axis=1) if g.shape[0] else np.zeros(0, dtype=np.int64)
    spurious = int(np.sum(np.min(d, axis=0) > gate_m)) if g.shape[0] else m.shape[0]
    return AlignedLandmarkError(d[np.arange(g.shape[0]), nearest], nearest.astype(np.int64),
                                spurious)


def _segments_block(origins: FloatArray, targets: FloatArray, segments: FloatArray) -> BoolArray:
    """(P, R): the open sight line origin[p] → target[r] crosses any segment."""
    if segments.size == 0:
        return np.zeros((origins.shape[0], targets.shape[0]), dtype=bool)
    o = origins[:, None, None, :]  # (P, 1, 1, 2)
    d = targets[None, :, None, :] - o  # (P, R, 1, 2)
    a, b = segments[None, None, :, :2], segments[None, None, :, 2:]  # (1, 1, S, 2)
    e = b - a
    denom = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
    w = a - o
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * e[..., 1] - w[..., 1] * e[..., 0]) / denom  # along the sight line
        u = (w[..., 0] * d[..., 1] - w[..., 1] * d[..., 0]) / denom  # along the segment
    hit = (np.abs(denom) > 1e-12) & (t > 1e-9) & (t < 1.0 - 1e-9) & (u >= 0.0) & (u <= 1.0)
    return np.asarray(hit.any(axis=2))


def rods_in_view(poses: npt.ArrayLike, rods: npt.ArrayLike, *,
                 laser_mount: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 max_range_m: float = 8.0, fov_rad: float = math.pi,
                 segments: npt.ArrayLike | None = None, chunk: int = 256) -> BoolArray:
    """Rods that were, at some pose, within ``max_range_m`` of the laser and inside its FOV.

    ``laser_mount`` is the laser pose in base_link (x, y, yaw); with ``segments`` (M, 4)
    a rod also needs a line of sight from the laser (walls and boxes occlude).
    """
    p = np.asarray(poses, dtype=float).reshape(-1, 3)
    r = np.asarray(rods, dtype=float).reshape(-1, 2)
    segs = np.zeros((0, 4)) if segments is None else np.asarray(segments, dtype=float).reshape(-1, 4)
    seen = np.zeros(r.shape[0], dtype=bool)
    if p.size == 0 or r.size == 0:
        return seen
    mx, my, myaw = laser_mount
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    lx, ly = p[:, 0] + c * mx - s * my, p[:, 1] + s * mx + c * my
    lyaw = p[:, 2] + myaw
    for i in range(0, p.shape[0], chunk):
        sl = slice(i, i + chunk)
        dx = r[None, :, 0] - lx[sl, None]
        dy = r[None, :, 1] - ly[sl, None]
        rng = np.hypot(dx, dy)
        bearing = wrap_angles(np.arctan2(dy, dx) - lyaw[sl, None])
        ok = (rng <= max_range_m) & (np.abs(bearing) <= 0.5 * fov_rad)
        if segs.size and ok.any():
            origins = np.stack([lx[sl], ly[sl]], axis=1)
            ok &= ~_segments_block(origins, r, segs)
        seen |= ok.any(axis=0)
    return seen


def landmark_summary(match: LandmarkMatch, passed: BoolArray | None = None) -> dict[str, object]:
    """Landmark RMSE and counts; ``passed`` marks the rods the AGV came close enough to map."""
    n_rods = int(match.estimate_of_rod.size)
    out: dict[str, object] = {
        "rmse_m": rmse(match.errors_m),
        "max_m": finite_max(match.errors_m),
        "estimated": int(match.rod_of_estimate.size),
        "mapped": int(match.mapped.sum()),
        "in_world": n_rods,
        "duplicates": int(match.duplicates),
        "duplicate_rods": [int(i) for i in match.duplicate_rods],
        "spurious": int(match.spurious),
        "unmapped_rods": [int(i) for i in np.flatnonzero(~match.mapped)],
    }
    if passed is not None:
        passed = np.asarray(passed, dtype=bool)
        out["passed_within_range"] = int(passed.sum())
        out["passed_mapped"] = int((passed & match.mapped).sum())
        out["passed_unmapped_rods"] = [int(i) for i in np.flatnonzero(passed & ~match.mapped)]
        dup = np.zeros(n_rods, dtype=bool)
        dup[match.duplicate_rods] = True
        out["passed_mapped_exactly_once"] = bool(np.all(match.mapped[passed])
                                                 and not dup[passed].any())
    return out


def clutter_landmarks(map_xy: npt.ArrayLike, circles: npt.ArrayLike,
                      paths: Sequence[npt.ArrayLike] = (), gate_m: float = 0.3
                      ) -> npt.NDArray[np.int64]:
    """Indices of map landmarks on clutter: within ``gate_m`` of the surface of a circle
    (N, 3: x, y, diameter — table legs, posts) or of a polyline in ``paths`` (where a
    walker's legs go)."""
    m = np.asarray(map_xy, dtype=float).reshape(-1, 2)
    c = np.asarray(circles, dtype=float).reshape(-1, 3)
    near = np.zeros(m.shape[0], dtype=bool)
    if c.size:
        d = np.hypot(m[:, None, 0] - c[None, :, 0], m[:, None, 1] - c[None, :, 1])
        near |= np.any(d - 0.5 * c[None, :, 2] <= gate_m, axis=1)
    for path in paths:
        p = np.asarray(path, dtype=float).reshape(-1, 2)
        for a, b in zip(p[:-1], p[1:], strict=True):
            ab = b - a
            t = np.clip(((m - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
            near |= np.hypot(*(m - (a + t[:, None] * ab)).T) <= gate_m
    return np.flatnonzero(near)


#: Scale factors of the odometry calibration, as /slam/status carries them
#: (agv_slam.pipeline_io.ODOMETRY_SCALE_KEYS): left radius, right radius, separation.
CALIBRATION_KEYS = ("odometry_scale_left_radius", "odometry_scale_right_radius",
                    "odometry_scale_separation")


def calibration_summary(t_s: npt.ArrayLike, scales: npt.ArrayLike, sigmas: npt.ArrayLike,
                        true_scales: Sequence[float] | None = None,
                        tolerance: float = 0.002) -> dict[str, object]:
    """The odometry calibration of a run from the /slam/status samples: (N,) times [s],
    (N, 3) scale factors and their (N, 3) standard deviations (left radius, right radius,
    separation). The final estimate and σ per factor; with ``true_scales`` (the simulated
    body) the final error and the first time from which every factor stays within
    ``tolerance`` (relative) of the truth (None if never). {} without samples."""
    t = np.asarray(t_s, dtype=float).reshape(-1)
    k = np.asarray(scales, dtype=float).reshape(-1, 3)
    sd = np.asarray(sigmas, dtype=float).reshape(-1, 3)
    if not t.size:
        return {}
    names = ("left_radius", "right_radius", "separation")
    out: dict[str, object] = {"samples": int(t.size)}
    for i, n in enumerate(names):
        out[n] = float(k[-1, i])
        out[f"{n}_sigma"] = float(sd[-1, i])
    if true_scales is not None:
        truth = np.asarray(true_scales, dtype=float).reshape(3)
        rel = np.abs(k - truth) / truth
        for i, n in enumerate(names):
            out[f"{n}_true"] = float(truth[i])
            out[f"{n}_error"] = float(k[-1, i] - truth[i])
        out["tolerance"] = tolerance
        bad = np.flatnonzero(np.any(rel > tolerance, axis=1))
        if not bad.size:
            out["within_tolerance_from_s"] = float(t[0])
        elif bad[-1] + 1 < t.size:
            out["within_tolerance_from_s"] = float(t[bad[-1] + 1])
        else:
            out["within_tolerance_from_s"] = None
    return out


#: Accuracy targets of the demo with SLAM in the loop (make demo, make sweep).
TARGETS = {
    "tracking_rmse_m": 0.03,
    "tracking_max_m": 0.10,
    "slam_rmse_m": 0.03,
    "landmark_rmse_m": 0.03,
}


def check_targets(metrics: dict[str, object]) -> list[str]:
    """Targets a metrics dict (report.py layout) misses, one line each; [] = all met."""
    def get(*keys: str) -> float:
        v: object = metrics
        for k in keys:
            v = v.get(k, math.nan) if isinstance(v, dict) else math.nan
        return float(v) if isinstance(v, (int, float)) else math.nan

    checks = [
        ("tracking RMSE", get("tracking", "rmse_m"), TARGETS["tracking_rmse_m"]),
        ("tracking max", get("tracking", "max_m"), TARGETS["tracking_max_m"]),
        ("SLAM pose RMSE", get("slam_pose", "rmse_m"), TARGETS["slam_rmse_m"]),
        ("landmark RMSE", get("landmarks", "rmse_m"), TARGETS["landmark_rmse_m"]),
    ]
    missed = [f"{name} {val * 100:.1f} cm > {lim * 100:.0f} cm" if math.isfinite(val)
              else f"{name}: no data" for name, val, lim in checks
              if not (math.isfinite(val) and val <= lim)]
    lm = metrics.get("landmarks")
    if isinstance(lm, dict) and lm.get("on_clutter"):
        missed.append(f"{lm['on_clutter']} landmarks on clutter (legs, posts, a walker's "
                      f"path): {lm.get('on_clutter_xy')}")
    if isinstance(lm, dict) and lm.get("passed_mapped_exactly_once") is False:
        missed.append(f"rods passed within range not mapped exactly once: unmapped "
                      f"{lm.get('passed_unmapped_rods')}, duplicated {lm.get('duplicate_rods')}")
    return missed
