"""Global relocalization: the robot pose from one scan's rods matched against a landmark map.

Pure numpy. Pairs of detections vote for pairs of map landmarks at the same distance; each
vote is a pose, verified with every detection (inliers, Gauss-Newton refinement, a chi^2
test, rods the pose predicts visible but not detected). Design notes: ``docs/maps.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from agv_msgs_py.geometry import wrap_angle, wrap_angles
from agv_slam.association import predicted_visible
from agv_slam.chi2 import chi2_quantile
from agv_slam.observation_model import laser_in_map, predict_range_bearing

FloatArray = npt.NDArray[np.float64]

#: Work a search may do per second of data while it runs (:meth:`RelocalizationSearch.advance`,
#: a scan's share the time since the previous scan), in votes: a two-point vote's pose and
#: k-d tree lookups, :data:`VOTE_BATCH` at a time (~4 us at 3 detections, more with more:
#: :data:`VOTE_COST_PER_DETECTION`); pairing a supported vote's detections costs
#: :data:`ASSIGN_COST` votes (~120 us), scoring a new set of pairs :data:`PRESCORE_COST`
#: (~135 us), verifying one ``VERIFY_COST_BASE + VERIFY_COST_PER_DETECTION · m`` (1.1 ms at
#: 3 detections, 1.7 ms at 12), each measured alone on the 2-core reference machine on the
#: 1000-rod map of ``bench/bench_relocalization.py``. 7000 is ~30 ms of CPU per second of
#: scans whatever the scan rate, the map's size and the detections per scan, so that
#: ``slam_offline`` replays a search at >= 20x real time per CPU-second with the detector and
#: the outputs (``bench/bench_lost_replay.py``); a scan with more work is searched on over the
#: next scans.
VOTES_PER_S = 7000
#: The most one scan may do (after a gap: ~5 ms of CPU), and a scan's share without a
#: previous one (1/25 s of data).
MAX_VOTES_PER_SCAN = 1200
FIRST_SCAN_VOTES = VOTES_PER_S // 25
#: A verification's cost in votes: its Gauss-Newton and pairing run over the m detections.
VERIFY_COST_BASE = 250
VERIFY_COST_PER_DETECTION = 20
#: The verification's Gauss-Newton stops at a step below this [m, rad]: a micrometre, far
#: below the sensor's noise (a 1e-9 bound's extra iteration cost ~14 % of a verification).
GN_STEP_TOLERANCE = 1e-6
#: Votes whose poses are computed and looked up at once (:meth:`RelocalizationSearch._support`).
VOTE_BATCH = 256
#: The cost in votes of pairing a supported vote's detections (:meth:`ConstellationMatcher._assign`).
ASSIGN_COST = 30
#: The cost in votes of scoring a new set of pairs at its vote's pose (the landmarks in view
#: that it leaves undetected, from the k-d tree; ~135 us).
PRESCORE_COST = 34
#: A vote's cost grows with the scan's detections (its support is one k-d lookup per
#: detection): ``VOTE_COST_BASE + VOTE_COST_PER_DETECTION · m`` votes, 1 at m = 3
#: (measured alone on the 1000-rod map: 2.6 + 0.46·m us for its pose, lookups and loop).
VOTE_COST_BASE = 0.65
VOTE_COST_PER_DETECTION = 0.115


@dataclass(frozen=True)
class RelocalizationParams:
    """What the matcher needs to know of the sensor and how strict it is."""

    range_sigma_m: float = 0.015
    bearing_sigma_rad: float = 0.005
    laser_mount: tuple[float, float, float] = (0.45, 0.0, 0.0)  # (x, y, yaw) in base_link
    max_range_m: float = 7.5  # landmarks predicted visible up to this range
    half_fov_rad: float = 1.48
    occlusion_radius_m: float = 0.05
    min_inliers: int = 3  # detections a pose must explain
    min_baseline_m: float = 0.5  # shorter detection pairs do not vote (weak yaw)
    max_seed_pairs: int = 30  # longest detection pairs that vote
    seed_radius_m: float = 0.3  # inlier radius of a two-point vote, before refinement
    probability: float = 0.999  # chi^2 quantile of the verification
    ambiguity_margin: int = 1  # the best score must beat any other distinct pose by this
    distinct_xy_m: float = 0.5  # poses farther apart than this are distinct hypotheses ...
    distinct_yaw_rad: float = 0.3  # ... or turned by more than this


@dataclass(frozen=True)
class Hypothesis:
    """A verified pose: base_link in map, its covariance, the correspondences."""

    pose: FloatArray  # (x [m], y [m], yaw [rad])
    covariance: FloatArray  # 3x3, (J^T W J)^-1 at the refined pose
    matches: tuple[tuple[int, int], ...]  # (detection, landmark)
    nis: float  # sum of the matches' normalized squared residuals
    nis_bound: float  # chi^2(2m - 3) quantile it passed
    missed: int  # landmarks predicted visible at the pose and not matched

    @property
    def score(self) -> int:
        """Matched detections minus landmarks it predicts visible that were not detected."""
        return len(self.matches) - self.missed


@dataclass(frozen=True)
class Relocalization:
    """Outcome: ``found`` (one pose stands out), ``ambiguous`` (several explain the scan
    equally well: a symmetric layout, too few rods) or ``none``; hypotheses best first."""

    status: str
    hypotheses: tuple[Hypothesis, ...]

    @property
    def best(self) -> Hypothesis | None:
        return self.hypotheses[0] if self.hypotheses else None


def detections_in_base(z: FloatArray, mount: tuple[float, float, float]) -> FloatArray:
    """(k, 2) laser (range, bearing) → (k, 2) points in base_link."""
    mx, my, myaw = mount
    phi = z[:, 1] + myaw
    return np.column_stack([mx + z[:, 0] * np.cos(phi), my + z[:, 0] * np.sin(phi)])


def _weighted_se2(src: FloatArray, dst: FloatArray, w: FloatArray) -> FloatArray:
    """Pose (x, y, yaw) minimizing Σ w_i |R src_i + t − dst_i|² (weighted Umeyama, 2-D)."""
    ws = w / w.sum()
    mu_s, mu_d = ws @ src, ws @ dst
    a, b = src - mu_s, dst - mu_d
    c = (b * ws[:, None]).T @ a
    yaw = math.atan2(c[1, 0] - c[0, 1], c[0, 0] + c[1, 1])
    cy, sy = math.cos(yaw), math.sin(yaw)
    t = mu_d - np.array([cy * mu_s[0] - sy * mu_s[1], sy * mu_s[0] + cy * mu_s[1]])
    return np.array([t[0], t[1], yaw])


def _whitening_terms(x: FloatArray, L: FloatArray, sigma_l: FloatArray, z: FloatArray,
                     noise_var: tuple[float, float], mount: tuple[float, float, float]
                     ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """At pose ``x``: the (m, 2, 3) robot Jacobians of the landmarks ``L`` (Eq. 8), the
    inverses of their 2×2 innovation covariances ``R + H_L Σ_l H_Lᵀ`` (in closed form:
    adj(S) / det S) and the innovations ``z − ẑ`` (bearings wrapped)."""
    zhat, HR, HL = predict_range_bearing(x, L, mount)
    S = HL @ sigma_l @ HL.transpose(0, 2, 1)
    a = S[:, 0, 0] + noise_var[0]
    d = S[:, 1, 1] + noise_var[1]
    b = 0.5 * (S[:, 0, 1] + S[:, 1, 0])
    inv_det = 1.0 / (a * d - b * b)
    Sinv = np.empty_like(S)
    Sinv[:, 0, 0] = d * inv_det
    Sinv[:, 1, 1] = a * inv_det
    Sinv[:, 0, 1] = Sinv[:, 1, 0] = -b * inv_det
    nu = z - zhat
    nu[:, 1] = wrap_angles(nu[:, 1])
    return HR, Sinv, nu


class ConstellationMatcher:
    """Relocalization against one landmark map (pair distances indexed once)."""

    def __init__(self, landmarks: npt.ArrayLike, marginals: npt.ArrayLike | None,
                 params: RelocalizationParams) -> None:
        self.landmarks = np.asarray(landmarks, dtype=float).reshape(-1, 2)
        n = self.landmarks.shape[0]
        self.marginals = (np.zeros((n, 2, 2)) if marginals is None
                          else np.asarray(marginals, dtype=float).reshape(n, 2, 2))
        self.params = params
        i, j = np.triu_indices(n, k=1)
        d = np.hypot(*(self.landmarks[j] - self.landmarks[i]).T)
        order = np.argsort(d, kind="stable")
        self._pair_d, self._pair_i, self._pair_j = d[order], i[order], j[order]
        self._map_sigma2 = (np.trace(self.marginals, axis1=1, axis2=2).max() / 2.0
                            if n else 0.0)
        # scipy.spatial is imported here, not with the module: 0.35 s of every ekf_slam start
        # (python -X importtime) for a map index that localization alone builds
        from scipy.spatial import cKDTree

        self._tree = cKDTree(self.landmarks) if n else None

    @property
    def tree(self) -> Any:
        """The k-d tree of the map's landmarks (None for an empty map), for its other users."""
        return self._tree

    # --- hypothesis generation ---------------------------------------------------------------
    def _point_sigma(self, z: FloatArray) -> FloatArray:
        """Standard deviation of each detection's position (range and lever-armed bearing)."""
        p = self.params
        return np.sqrt(p.range_sigma_m ** 2 + (z[:, 0] * p.bearing_sigma_rad) ** 2
                       + self._map_sigma2)

    def _seed_ranges(self, q: FloatArray, sig: FloatArray
                     ) -> tuple[list[tuple[int, int, int, int]], npt.NDArray[np.int64]]:
        """The two-point votes of a scan, not built: each long detection pair (``ia``,
        ``ib``, longest first) with the range ``[lo, hi)`` of map pairs of its length, and
        the cumulative vote counts (two orientations per map pair)."""
        p = self.params
        k = q.shape[0]
        a, b = np.triu_indices(k, k=1)
        d = np.hypot(*(q[b] - q[a]).T)
        keep = np.flatnonzero(d >= p.min_baseline_m)
        keep = keep[np.argsort(-d[keep], kind="stable")][: p.max_seed_pairs]
        ranges = []
        for e in keep:
            ia, ib, dab = int(a[e]), int(b[e]), float(d[e])
            tol = 3.0 * math.hypot(sig[ia], sig[ib])
            lo = int(np.searchsorted(self._pair_d, dab - tol, side="left"))
            hi = int(np.searchsorted(self._pair_d, dab + tol, side="right"))
            ranges.append((ia, ib, lo, hi))
        counts = np.array([2 * (hi - lo) for _, _, lo, hi in ranges], dtype=np.int64)
        return ranges, np.concatenate(([0], np.cumsum(counts)))

    def _assign(self, pose: FloatArray, q: FloatArray, radius: FloatArray
                ) -> list[tuple[int, int]]:
        """One-to-one (detection, landmark) pairs within ``radius`` at ``pose``, nearest first."""
        c, s = math.cos(pose[2]), math.sin(pose[2])
        pm = np.column_stack([pose[0] + c * q[:, 0] - s * q[:, 1],
                              pose[1] + s * q[:, 0] + c * q[:, 1]])
        if self._tree is None:
            return []
        near = self._tree.query_ball_point(pm, radius, return_sorted=True)
        rows = [(da, lb) for da, lbs in enumerate(near) for lb in lbs]
        if not rows:
            return []
        cand = np.array(rows, dtype=np.intp)  # by detection, then landmark
        dist = np.hypot(pm[cand[:, 0], 0] - self.landmarks[cand[:, 1], 0],
                        pm[cand[:, 0], 1] - self.landmarks[cand[:, 1], 1])
        cand = cand[np.argsort(dist, kind="stable")]
        used_d: set[int] = set()
        used_l: set[int] = set()
        out = []
        for da, lb in cand.tolist():
            if da not in used_d and lb not in used_l:
                used_d.add(da)
                used_l.add(lb)
                out.append((da, lb))
        return sorted(out)

    # --- verification -----------------------------------------------------------------------
    def _refine(self, pose: FloatArray, z: FloatArray, matches: list[tuple[int, int]]
                ) -> tuple[FloatArray, FloatArray, float]:
        """Gauss-Newton on the (range, bearing) residuals of the matches (landmarks fixed,
        their marginals added to R): refined pose, its covariance, the NIS sum."""
        p = self.params
        det = np.array([m[0] for m in matches])
        lm = np.array([m[1] for m in matches])
        L = self.landmarks[lm]
        sigma_l = self.marginals[lm]
        zd = z[det]
        noise = (p.range_sigma_m ** 2, p.bearing_sigma_rad ** 2)
        x = pose.copy()
        for _ in range(5):
            HR, Sinv, nu = _whitening_terms(x, L, sigma_l, zd, noise, p.laser_mount)
            JtW = HR.transpose(0, 2, 1) @ Sinv  # (m, 3, 2)
            A = np.einsum("mij,mjk->ik", JtW, HR)
            g = np.einsum("mij,mj->i", JtW, nu)
            try:
                dx = np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                break
            x = x + dx
            x[2] = wrap_angle(float(x[2]))
            if float(np.max(np.abs(dx))) < GN_STEP_TOLERANCE:
                break
        HR, Sinv, nu = _whitening_terms(x, L, sigma_l, zd, noise, p.laser_mount)
        nis = float(np.einsum("mi,mij,mj->", nu, Sinv, nu))
        A = np.einsum("mji,mjk,mkl->il", HR, Sinv, HR)
        try:
            cov = np.linalg.inv(A)
        except np.linalg.LinAlgError:
            cov = np.full((3, 3), np.inf)
        return x, 0.5 * (cov + cov.T), nis

    def _verify(self, seed: FloatArray, z: FloatArray, q: FloatArray, sig: FloatArray
                ) -> Hypothesis | None:
        p = self.params
        matches = self._assign(seed, q, np.full(q.shape[0], p.seed_radius_m))
        if len(matches) < p.min_inliers:
            return None
        gate = math.sqrt(chi2_quantile(p.probability, 2))
        pose = seed
        for _ in range(3):  # refine, re-assign at the refined pose, until the set is stable
            pose, cov, nis = self._refine(pose, z, matches)
            again = self._assign(pose, q, gate * sig)
            if again == matches or len(again) < p.min_inliers:
                break
            matches = again
        if len(matches) < p.min_inliers:
            return None
        pose, cov, nis = self._refine(pose, z, matches)
        dof = 2 * len(matches) - 3
        bound = chi2_quantile(p.probability, dof)
        if not (nis <= bound and np.all(np.isfinite(cov))):
            return None
        return Hypothesis(pose, cov, tuple(matches), nis, bound,
                          self._missed(pose, [m[1] for m in matches]))

    def _missed(self, pose: FloatArray, matched: list[int]) -> int:
        """Landmarks the laser at ``pose`` should see (in range and field of view, not
        occluded) that are not in ``matched``: those within range, from the k-d tree."""
        p = self.params
        sx, sy = laser_in_map(pose, p.laser_mount)[:2]
        assert self._tree is not None
        in_range = np.asarray(self._tree.query_ball_point((sx, sy), p.max_range_m,
                                                          return_sorted=True), dtype=np.intp)
        zhat = predict_range_bearing(pose, self.landmarks[in_range], p.laser_mount)[0]
        visible = predicted_visible(zhat, p.max_range_m, p.half_fov_rad, p.occlusion_radius_m)
        visible[np.isin(in_range, matched)] = False
        return int(np.count_nonzero(visible))

    def match(self, z: npt.ArrayLike, prior: tuple[FloatArray, FloatArray] | None = None
              ) -> Relocalization:
        """Relocalize from one scan's detections ``z`` (k, 2) laser (range, bearing), all
        of its votes at once (:meth:`start`, then the search to its end)."""
        search = self.start(z, prior)
        search.advance(None)
        return search.result()

    def start(self, z: npt.ArrayLike, prior: tuple[FloatArray, FloatArray] | None = None
              ) -> RelocalizationSearch:
        """A search over one scan's detections ``z`` (k, 2) laser (range, bearing): its
        two-point votes verified ``budget`` at a time (:meth:`RelocalizationSearch.advance`),
        the decision taken when all are (:meth:`RelocalizationSearch.result`).

        ``prior`` (mean pose, 3x3 covariance) drops hypotheses outside its 99.9 % region
        (a rough start: which half of the hall, which way the AGV faces). Found when the
        best hypothesis's score beats every distinct other by ``ambiguity_margin``.
        """
        return RelocalizationSearch(self, z, prior)


class RelocalizationSearch:
    """One scan's global relocalization, spread over calls (see
    :meth:`ConstellationMatcher.start`): the result is the same however it is sliced."""

    def __init__(self, matcher: ConstellationMatcher, z: npt.ArrayLike,
                 prior: tuple[FloatArray, FloatArray] | None) -> None:
        p = matcher.params
        self._m = matcher
        zz = np.asarray(z, dtype=float).reshape(-1, 2)
        self._z = zz[np.all(np.isfinite(zz), axis=1)]
        #: each distinct set of (detection, landmark) pairs a vote gave: its score at the
        #: vote's pose (pairs less landmarks in view not detected) and the pose
        self._keys: dict[tuple[tuple[int, int], ...], tuple[int, FloatArray]] = {}
        self._queue: list[tuple[tuple[tuple[int, int], ...], FloatArray]] | None = None
        self._hyps: list[Hypothesis] = []
        self._prior_mean: FloatArray | None = None
        self._prior_inv: FloatArray | None = None
        self._prior_bound = chi2_quantile(0.999, 3)
        if prior is not None:
            self._prior_mean = np.asarray(prior[0], dtype=float).reshape(3)
            self._prior_inv = np.linalg.pinv(np.asarray(prior[1], dtype=float).reshape(3, 3))
        self._next = 0
        self.spent = 0.0  # the work the last advance() did, in votes
        #: the votes v0 … v1 − 1 whose poses and support were computed last
        self._batch: tuple[int, int, FloatArray, list[int]] | None = None
        self._best = -math.inf  # the best score of a set of pairs so far
        self._trivial = (self._z.shape[0] < p.min_inliers
                         or matcher.landmarks.shape[0] < p.min_inliers)
        if self._trivial:
            self._q = self._sig = np.zeros((0, 2))
            #: (detection a, detection b, first and end map pair) of each voting pair
            self._range_rows = np.zeros((0, 4), dtype=np.intp)
            self._offsets = np.zeros(1, dtype=np.int64)
            return
        self._q = detections_in_base(self._z, p.laser_mount)
        self._sig = matcher._point_sigma(self._z)
        ranges, self._offsets = matcher._seed_ranges(self._q, self._sig)
        self._range_rows = np.array(ranges, dtype=np.intp).reshape(-1, 4)

    @property
    def votes(self) -> int:
        """Two-point votes of this scan in all."""
        return int(self._offsets[-1])

    @property
    def done(self) -> bool:
        return self._next >= self.votes and self._queue is not None and not self._queue

    def advance(self, budget: float | None) -> bool:
        """Do the next ``budget`` votes of work (None: all that is left); True when done.

        First every vote's pose pairs the detections within ``seed_radius_m`` of a
        landmark (one k-d tree lookup); a new set of pairs is scored there like a
        hypothesis (pairs less the landmarks in view left undetected). Then the sets are
        verified, best score first, down to the best score less ``ambiguity_margin``: one
        below cannot compete with the best (it could not make the scan ambiguous).
        """
        m, p = self._m, self._m.params
        limit = math.inf if budget is None else float(budget)
        spent = 0.0  # work of this call so far; an operation that would pass the limit
        # waits for the next call, unless nothing was done yet (so every call progresses)

        def affords(cost: float) -> bool:
            return spent == 0.0 or spent + cost <= limit

        seed_r = np.full(self._q.shape[0], p.seed_radius_m)
        vote = VOTE_COST_BASE + VOTE_COST_PER_DETECTION * self._q.shape[0]
        while self._next < self.votes and affords(vote):
            v0, v1, poses, support = self._vote_batch((limit - spent) / vote)
            for v in range(self._next, v1):
                # a set of pairs scores at most its size, its size at most the vote's
                # support: below the best so far less the margin it can never be verified
                need = max(p.min_inliers, self._best - p.ambiguity_margin)
                work = support[v - v0] >= need
                if not affords(vote + (ASSIGN_COST + PRESCORE_COST if work else 0.0)):
                    break
                self._next = v + 1
                spent += vote
                if not work:
                    continue
                spent += ASSIGN_COST
                seed = poses[v - v0]
                key = tuple(m._assign(seed, self._q, seed_r))
                if len(key) >= need and key not in self._keys:
                    spent += PRESCORE_COST
                    score = len(key) - m._missed(seed, [lb for _, lb in key])
                    self._keys[key] = (score, seed)
                    self._best = max(self._best, score)
            else:
                continue
            break  # the limit: on with the next call
        if self._next < self.votes:
            self.spent = spent
            return False
        if self._queue is None:
            best = max((sc for sc, _ in self._keys.values()), default=0)
            floor = best - p.ambiguity_margin
            kept = [(-sc, i, k, sd) for i, (k, (sc, sd)) in enumerate(self._keys.items())
                    if sc >= floor]  # the few that compete, then sorted: best first
            self._queue = [(k, sd) for _, _, k, sd in sorted(kept, key=lambda t: t[:2])]
        verify = VERIFY_COST_BASE + VERIFY_COST_PER_DETECTION * self._q.shape[0]
        while self._queue and affords(verify):
            _, seed = self._queue.pop(0)
            spent += verify
            h = m._verify(seed, self._z, self._q, self._sig)
            if h is None:
                continue
            if self._prior_mean is not None and self._prior_inv is not None:
                d = h.pose - self._prior_mean
                d[2] = wrap_angle(float(d[2]))
                if float(d @ self._prior_inv @ d) > self._prior_bound:
                    continue
            self._hyps.append(h)
        self.spent = spent
        return self.done

    def _vote_batch(self, room: float) -> tuple[int, int, FloatArray, list[int]]:
        """The votes from the next one on, with their poses and support: the batch computed
        last (up to :data:`VOTE_BATCH` votes, at most ``room``: the votes the budget allows)
        while it still holds the next vote (a call that stopped inside it goes on with it),
        else a new one from the next vote."""
        b = self._batch
        if b is not None and b[0] <= self._next < b[1]:
            return b
        v0 = self._next
        v1 = max(int(min(self.votes, v0 + min(room, VOTE_BATCH))), v0 + 1)
        poses = self._vote_poses(v0, v1)
        self._batch = (v0, v1, poses, self._support(poses).tolist())
        return self._batch

    def _vote_poses(self, v0: int, v1: int) -> FloatArray:
        """The (v1 − v0, 3) poses of the votes ``v0`` … ``v1 − 1``: vote ``k`` of a detection
        pair's range is map pair ``lo + k // 2`` in orientation ``k % 2``, and its pose the one
        that puts the two detections on the two landmarks (their midpoints on each other,
        their directions aligned; yaw wrapped)."""
        m = self._m
        v = np.arange(v0, v1, dtype=np.int64)
        e = np.searchsorted(self._offsets, v, side="right") - 1
        k = v - self._offsets[e]
        ia, ib, lo = (self._range_rows[e, c] for c in range(3))
        pair = lo + k // 2
        flip = (k % 2) == 1
        li = np.where(flip, m._pair_j[pair], m._pair_i[pair])
        lj = np.where(flip, m._pair_i[pair], m._pair_j[pair])
        q, L = self._q, m.landmarks
        dq = q[ib] - q[ia]
        dL = L[lj] - L[li]
        yaw = wrap_angles(np.arctan2(dL[:, 1], dL[:, 0]) - np.arctan2(dq[:, 1], dq[:, 0]))
        c, s = np.cos(yaw), np.sin(yaw)
        mid_q = 0.5 * (q[ia] + q[ib])
        mid_l = 0.5 * (L[li] + L[lj])
        tx = mid_l[:, 0] - (c * mid_q[:, 0] - s * mid_q[:, 1])
        ty = mid_l[:, 1] - (s * mid_q[:, 0] + c * mid_q[:, 1])
        return np.column_stack((tx, ty, yaw))

    def _support(self, poses: FloatArray) -> npt.NDArray[np.intp]:
        """For each vote pose (:meth:`_vote_poses`), how many detections it puts within
        ``seed_radius_m`` of some landmark: one k-d tree query for all of them (the radius
        widened by 1 µm: the tree's bound is strict, :meth:`ConstellationMatcher._assign`'s
        inclusive). The set of pairs ``_assign`` gives at the pose is at most that large and
        scores at most its size, so a vote whose support is below ``min_inliers`` or the
        best score so far less ``ambiguity_margin`` is skipped: every set that the final
        ranking keeps (score ≥ best − margin) is still found, first at the same vote, so
        the decision is the one of the search without the skips."""
        m, p, q = self._m, self._m.params, self._q
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        tx, ty = poses[:, 0], poses[:, 1]
        px = tx[:, None] + c[:, None] * q[None, :, 0] - s[:, None] * q[None, :, 1]
        py = ty[:, None] + s[:, None] * q[None, :, 0] + c[:, None] * q[None, :, 1]
        assert m._tree is not None  # not trivial: the map has landmarks
        d, _ = m._tree.query(np.column_stack((px.reshape(-1), py.reshape(-1))), k=1,
                             distance_upper_bound=p.seed_radius_m + 1e-6)
        return np.isfinite(d).reshape(poses.shape[0], q.shape[0]).sum(axis=1)  # type: ignore[no-any-return]

    def result(self) -> Relocalization:
        """The decision on this scan (the search must be done)."""
        if not self.done:
            raise ValueError("the relocalization search is not done: advance() it further")
        p = self._m.params
        hyps = sorted(self._hyps, key=lambda h: (-h.score, h.nis))
        distinct: list[Hypothesis] = []
        kept = np.empty((len(hyps), 3))  # the poses of ``distinct``
        for h in hyps:
            k = len(distinct)
            if k and not np.all(
                    (np.hypot(h.pose[0] - kept[:k, 0], h.pose[1] - kept[:k, 1]) > p.distinct_xy_m)
                    | (np.abs(wrap_angles(h.pose[2] - kept[:k, 2])) > p.distinct_yaw_rad)):
                continue  # within distinct_xy_m and distinct_yaw_rad of a better one
            kept[k] = h.pose
            distinct.append(h)
        if not distinct:
            return Relocalization("none", ())
        if len(distinct) > 1 and distinct[0].score - distinct[1].score < p.ambiguity_margin:
            return Relocalization("ambiguous", tuple(distinct))
        return Relocalization("found", tuple(distinct))
