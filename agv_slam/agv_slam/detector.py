"""Pole-landmark detection in one 2D laser scan: numpy (the reference) and a C extension
(``_detector_c.c``) that gives identical results; no rclpy.

Design notes: ``docs/design.md`` (detector.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from agv_slam import detector_base as base
from agv_slam.detector_base import (
    DetectorConfig,
    ScanError,
    as_f64,
    check_increment,
    compiled_detector,
)
from agv_slam.rod_fit import diameter_bounds, rod_diameters

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
RealArray = npt.NDArray[np.floating[Any]]

#: Stand-in for +inf in range arithmetic (keeps inf - inf out of the hot path) [m].
_FAR_M = 1e9
#: Largest finite float: only +inf is beyond it.
_MAX_FLOAT = float(np.finfo(np.float64).max)
#: Shortest range ever taken as a return (0 is a common "invalid" filler) [m].
_MIN_HIT_M = 1e-3


class _Scan(NamedTuple):
    """A scan's ranges [m] classified (see docs/design.md)."""

    r: FloatArray
    hit: npt.NDArray[np.bool_]  # returns, at any range up to the scan's limit
    far: npt.NDArray[np.bool_]  # no return up to the scan's limit
    far_range_m: float  # range standing in for a far beam: the scan's limit (or _FAR_M)
    report_max_m: float  # rods with their surface beyond this are not reported


def _limits(ranges: npt.ArrayLike, angle_min: float, angle_increment: float,
            cfg: DetectorConfig, scan_range_min: float | None, scan_range_max: float | None
            ) -> tuple[FloatArray, float, float]:
    """float64 ranges and the range limits (lo, hi) of a hit, input checked (_prepare)."""
    r = np.asarray(ranges, dtype=np.float64)
    if r.ndim != 1:
        raise ScanError("bad_ranges", f"ranges must be one-dimensional, got shape {r.shape}")
    if not math.isfinite(angle_min):
        raise ScanError("bad_angles", f"non-finite angle_min {angle_min}")
    check_increment(angle_increment, r.size)
    lo, hi = max(cfg.min_range_m, _MIN_HIT_M), math.inf
    if scan_range_min is not None and math.isfinite(scan_range_min):
        lo = max(lo, scan_range_min)
    if scan_range_max is not None and math.isfinite(scan_range_max) and scan_range_max > lo:
        hi = float(scan_range_max)
    return r, lo, hi


def _prepare(ranges: npt.ArrayLike, angle_min: float, angle_increment: float,
             cfg: DetectorConfig, scan_range_min: float | None, scan_range_max: float | None
             ) -> _Scan:
    """float64 ranges, hit and far masks and the range limits (see docs/design.md).

    Without ``scan_range_max`` every finite range is a return and only ``+inf`` is far.
    """
    r, lo, hi = _limits(ranges, angle_min, angle_increment, cfg, scan_range_min,
                        scan_range_max)
    far = r > min(hi, _MAX_FLOAT)  # +inf included, NaN excluded
    hit = r >= lo
    hit &= ~far
    if r.size >= 3 and far.any():  # a lone no-return between two returns: a dropout
        lone = far[1:-1] & hit[:-2]
        lone &= hit[2:]
        if lone.any():
            far[1:-1] &= ~lone
    return _Scan(r, hit, far, min(hi, _FAR_M), min(cfg.max_range_m, hi))


@dataclass(frozen=True)
class Rods:
    """Rods found in one scan, by bearing: centres in the scan frame and their diameters.

    ``diameter_min_m``/``diameter_max_m`` are the hard bounds from the beams
    (:func:`diameter_bounds`) that each rod passed the diameter test with;
    :attr:`diameter_m` is the estimate within them and :attr:`diameter_sigma_m` its
    standard deviation (:func:`rod_diameters`), computed when first asked for from the
    beams kept here (the points alone do not pay for the circle fit).
    """

    points: FloatArray  # (N, 2) rod centres [m]
    diameter_min_m: FloatArray  # (N,) [m]
    diameter_max_m: FloatArray  # (N,) [m]
    beams: IntArray  # (N,) beams that hit each rod
    r_mean_m: FloatArray  # (N,) mean range of those beams [m]
    middle_extent_rad: FloatArray  # (N,) angular extent midway between the bounds' [rad]
    #: (ranges [m], bearings [rad]) of those beams, rod by rod, when asked for
    hits: Callable[[], tuple[FloatArray, FloatArray]] = field(repr=False, compare=False)

    range_sigma_m: float = 0.0  # the laser's range noise, for the estimate [m]

    @cached_property
    def _estimate(self) -> tuple[FloatArray, FloatArray]:
        x, y = _hit_points(self)
        return rod_diameters(x, y, self.beams, self.r_mean_m,
                             self.diameter_min_m, self.diameter_max_m, self.middle_extent_rad,
                             self.range_sigma_m)

    @property
    def diameter_m(self) -> FloatArray:
        """(N,) diameter estimates [m] (:func:`rod_diameters`)."""
        return self._estimate[0]

    @property
    def diameter_sigma_m(self) -> FloatArray:
        """(N,) standard deviations of :attr:`diameter_m` [m] (inf where D_max is)."""
        return self._estimate[1]

    def __len__(self) -> int:
        return int(self.points.shape[0])


def _no_hits() -> tuple[FloatArray, FloatArray]:
    return np.zeros(0), np.zeros(0)


def _no_rods() -> Rods:
    z = np.zeros(0)
    return Rods(np.zeros((0, 2)), z, z, np.zeros(0, dtype=np.intp), z, z, _no_hits)


def _is_rod(d_lo: FloatArray, d_hi: FloatArray, cfg: DetectorConfig) -> npt.NDArray[np.bool_]:
    """The rod diameter lies within ``diameter_tolerance_m`` of the bounds [D_min, D_max]."""
    tol = cfg.diameter_tolerance_m
    return (d_lo <= cfg.rod_diameter_m + tol) & (d_hi >= cfg.rod_diameter_m - tol)


def _indices_of(first: IntArray, last: IntArray) -> IntArray:
    """Every index of the runs first[j]..last[j], run after run."""
    length = last - first + 1
    starts = np.cumsum(length) - length
    return np.arange(int(length.sum())) - np.repeat(starts - first, length)


def _run_hits(a: IntArray, b: IntArray, rr: FloatArray, hit: npt.NDArray[np.bool_] | None,
              angle_min: float, angle_increment: float) -> tuple[FloatArray, FloatArray]:
    """spike: (ranges [m], bearings [rad]) of the beams a[j]..b[j], rod after rod; with
    ``hit``, only the hits among them."""
    pidx = _indices_of(a, b)
    if hit is not None:
        pidx = pidx[hit[pidx]]
    return rr[pidx], (angle_min + angle_increment * pidx).astype(np.float64)


def _segment_hits(s: IntArray, e: IntArray, rp: FloatArray, kp: IntArray, angle_min: float,
                  angle_increment: float) -> tuple[FloatArray, FloatArray]:
    """cluster: (ranges [m], bearings [rad]) of the padded beams s[j]..e[j], rod after rod."""
    pidx = _indices_of(s, e)
    return rp[pidx], (angle_min + angle_increment * kp[pidx]).astype(np.float64)


def _rod_centres(r_mean: FloatArray, n_beams: IntArray, bearing: RealArray,
                 spacing_rad: RealArray, radius: float) -> FloatArray:
    """Rod centres (k, 2) [m] from the mean range and bearing of the beams that hit them.

    The centre lies along the mean bearing (the middle of the first and last beam: the
    rod's edges lie symmetrically beyond them), at the mean range plus the mean depth
    from the hit surface to the centre. A beam at lateral offset d meets the surface
    sqrt(R² - d²) in front of the centre; over a random rod position the offsets of the
    beams that hit are uniform on [-R, R], giving the mean depth πR/4 (plain
    "mean range + R" overestimates the range by 0.21·R). A lone beam's neighbours missed
    the rod, so its offset is uniform on [-m, m] with m = min(R, s - R), s the beam
    spacing there, and the mean depth is (m·sqrt(R²-m²) + R²·asin(m/R)) / (2m).
    The radius is known: a free circle fit is unstable on 1–6 points.
    """
    depth = np.full(r_mean.size, 0.25 * math.pi * radius)
    single = n_beams == 1
    if single.any():
        m = np.clip(r_mean[single] * spacing_rad[single] - radius, 1e-9, radius)
        depth[single] = (m * np.sqrt(np.maximum(radius * radius - m * m, 0.0))
                         + radius * radius * np.arcsin(m / radius)) / (2.0 * m)
    rc = r_mean + depth
    out = np.empty((r_mean.size, 2))
    out[:, 0] = rc * np.cos(bearing)
    out[:, 1] = rc * np.sin(bearing)
    return out


def _segment_means(values: FloatArray, first: IntArray, last: IntArray) -> FloatArray:
    """Mean of ``values[first[j]:last[j] + 1]`` per j (ascending, non-overlapping runs)."""
    if last[-1] + 1 < values.size:
        bounds = np.empty(2 * first.size, dtype=np.intp)
        bounds[0::2] = first
        bounds[1::2] = last + 1
        sums = np.add.reduceat(values, bounds)[0::2]
    else:  # the last run ends the array: reduceat cannot take its end index
        csum = np.cumsum(values)
        sums = csum[last] - csum[first] + values[first]
    return sums / (last - first + 1)


# --- spike (the paper's detector) ------------------------------------------------------
def detect_spike(ranges: npt.ArrayLike, angle_min: float, angle_increment: float,
                 cfg: DetectorConfig, *, scan_range_min: float | None = None,
                 scan_range_max: float | None = None) -> FloatArray:
    """Rod centres [m] (N, 2) by the spike rule: the points of :func:`spike_rods`."""
    return spike_rods(ranges, angle_min, angle_increment, cfg, scan_range_min=scan_range_min,
                      scan_range_max=scan_range_max).points


def spike_rods(ranges: npt.ArrayLike, angle_min: float, angle_increment: float,
               cfg: DetectorConfig, *, scan_range_min: float | None = None,
               scan_range_max: float | None = None) -> Rods:
    """Rods by the spike rule (paper Sec. 2.3, after Riisgaard & Blas).

    Beam i is a spike when ``(r[i-1]-r[i]) + (r[i+1]-r[i]) > spike_threshold_m`` or one
    of the two differences alone exceeds ``spike_one_side_threshold_m``.
    What the textbook version gets wrong, and what is done here instead:

    * it reports the *surface* point hit by the beam; here the landmark is the rod
      centre (range + depth to the centre along the bearing, see :func:`_rod_centres`),
      so the EKF sees the same point from every side;
    * a rod wider than one beam yields one one-sided spike at *each* edge (two
      landmarks), and any object with a depth step spikes; here beams linked by range
      steps below ``spike_merge_gap_m`` form an object, and an object containing a spike
      gives one landmark over all its beams if it can be a rod: the nearest known beams
      beyond its ends passed it (farther, or no return; else it is partly hidden and
      its extent unknown) and its diameter bounds (:func:`diameter_bounds`, from its
      beams and those two) reach ``rod_diameter_m`` within ``diameter_tolerance_m``.
      Wider objects (walls seen head-on, box faces, posts) are dropped. A neighbour
      farther by more than the merge gap may be the object's own flank seen at grazing
      incidence: the object is then part of something wider and D_max bounds only the
      part (D_min always holds);
    * a no-return neighbour (+inf, or beyond the scan's ``range_max``) made the
      difference undefined or depended on the driver's filler value; here it stands at
      the scan's limit (nothing nearer), so a surface just short of that limit does not
      spike. Returns beyond ``max_range_m`` keep their range (only spikes beyond it are
      dropped). Unknown neighbours (NaN, below min range) never fire, and up to
      ``max_skipped_beams`` of them inside a rod are bridged when merging.

    Left as in the paper (so the cluster method is the default): a surface seen at
    grazing incidence, whose beams are farther apart in range than the merge gap, is a
    row of one-beam objects; the nearest of them, at a wall end or a box corner, stands
    in front of both neighbours, spikes and is a landmark.
    """
    if base.IMPLEMENTATION == "compiled":
        return _compiled_spike_rods(ranges, angle_min, angle_increment, cfg, scan_range_min,
                                    scan_range_max)
    r, hit, far, far_range, report_max = _prepare(ranges, angle_min, angle_increment, cfg,
                                                  scan_range_min, scan_range_max)
    n = r.size
    if n < 2 or not hit.any():
        return _no_rods()
    rr = np.where(hit, np.minimum(r, far_range), np.nan)  # huge returns: no precision loss
    rr[far] = far_range
    step = rr[1:] - rr[:-1]  # r[i+1] - r[i]; NaN next to unknown beams (never fires)
    t1 = cfg.spike_one_side_threshold_m
    spike = np.zeros(n, dtype=bool)
    spike[:-1] = step > t1  # right side
    spike[1:] |= step < -t1  # left side
    spike[1:-1] |= step[1:] - step[:-1] > cfg.spike_threshold_m  # both sides
    spike &= hit
    spike &= r <= report_max
    f = np.flatnonzero(spike)
    if f.size == 0:
        return _no_rods()
    known = hit | far
    some_unknown = not known.all()
    if some_unknown:
        # unknown beams take the last known range (bridging at most max_skipped_beams)
        idx = np.arange(n)
        last_known = np.maximum.accumulate(np.where(known, idx, 0))
        linked_r = rr[last_known]
        linkable = hit[last_known] & (idx - last_known <= cfg.max_skipped_beams)
        step = linked_r[1:] - linked_r[:-1]
    else:
        linkable = hit
    link = np.abs(step) <= cfg.spike_merge_gap_m
    link &= linkable[1:]
    link &= linkable[:-1]
    brk = np.flatnonzero(~link)
    run_start = np.concatenate(([0], brk + 1))
    run_end = np.concatenate((brk, [n - 1]))
    j = np.unique(np.searchsorted(run_start, f, side="right") - 1)  # one object per run
    a, b = run_start[j], run_end[j]
    if some_unknown:  # a run ends at its last hit, not on the unknown beams it bridged
        b = np.maximum.accumulate(np.where(hit, idx, 0))[b]
    # the run's hits and their mean range; the known beams beyond its ends
    if some_unknown:
        hsum = np.concatenate(([0.0], np.cumsum(np.where(hit, rr, 0.0))))
        hcount = np.concatenate(([0], np.cumsum(hit)))
        count = hcount[b + 1] - hcount[a]
        r_mean = (hsum[b + 1] - hsum[a]) / count
        kidx = np.flatnonzero(known)
        before = np.searchsorted(kidx, a) - 1
        after = np.searchsorted(kidx, b, side="right")
        has = (before >= 0) & (after < kidx.size)
        prev = kidx[np.maximum(before, 0)]
        nxt = kidx[np.minimum(after, kidx.size - 1)]
    else:
        count = b - a + 1
        r_mean = _segment_means(rr, a, b)
        has = (a > 0) & (b < n - 1)
        prev, nxt = np.maximum(a - 1, 0), np.minimum(b + 1, n - 1)
    passed = has & (rr[prev] > rr[a]) & (rr[nxt] > rr[b])  # far beams stand at the limit
    extent_lo = (b - a) * angle_increment
    extent_hi = (nxt - prev) * angle_increment
    d_lo, d_hi = diameter_bounds(r_mean, extent_lo, extent_hi)
    keep = _is_rod(d_lo, d_hi, cfg)
    keep &= passed
    keep &= r_mean <= report_max
    if not keep.all():
        a, b, r_mean, count = a[keep], b[keep], r_mean[keep], count[keep]
        extent_lo, extent_hi = extent_lo[keep], extent_hi[keep]
        d_lo, d_hi = d_lo[keep], d_hi[keep]
        if a.size == 0:
            return _no_rods()
    middle = 0.5 * (extent_lo + extent_hi)
    bearing = angle_min + (0.5 * angle_increment) * (a + b)
    spacing = np.full(a.size, angle_increment)

    def hits() -> tuple[FloatArray, FloatArray]:
        return _run_hits(a, b, rr, hit if some_unknown else None, angle_min, angle_increment)

    return Rods(_rod_centres(r_mean, count, bearing, spacing, cfg.rod_radius_m), d_lo, d_hi,
                count.astype(np.intp), r_mean, middle, hits, cfg.range_sigma_m)


# --- cluster (default) -----------------------------------------------------------------
def breakpoint_ratio(angle_increment: float, breakpoint_angle_rad: float) -> float:
    """Adaptive breakpoint gap per metre of range, sin(Δφ)/sin(λ-Δφ) (Borges & Aldon 2004)."""
    if breakpoint_angle_rad <= angle_increment:
        raise ScanError("bad_increment", f"angle_increment {angle_increment} rad is not below "
                        f"the breakpoint angle {breakpoint_angle_rad} rad")
    return math.sin(angle_increment) / math.sin(breakpoint_angle_rad - angle_increment)


def detect_cluster(ranges: npt.ArrayLike, angle_min: float, angle_increment: float,
                   cfg: DetectorConfig, *, scan_range_min: float | None = None,
                   scan_range_max: float | None = None) -> FloatArray:
    """Rod centres [m] (N, 2) by segmentation and shape tests: the points of
    :func:`cluster_rods`."""
    return cluster_rods(ranges, angle_min, angle_increment, cfg, scan_range_min=scan_range_min,
                        scan_range_max=scan_range_max).points


def cluster_rods(ranges: npt.ArrayLike, angle_min: float, angle_increment: float,
                 cfg: DetectorConfig, *, scan_range_min: float | None = None,
                 scan_range_max: float | None = None) -> Rods:
    """Rods by segmentation and shape tests (the default method).

    1. Unknown beams are dropped; hits i, j adjacent among the rest (at most
       ``max_skipped_beams`` unknown beams between) are one segment when
       ``|r_i - r_j| <= cluster_gap_m + min(r_i, r_j)·sin(Δφ)/sin(λ - Δφ)`` — a gap
       proportional to range (adaptive breakpoint, λ = ``cluster_breakpoint_angle_rad``).
    2. A segment must stand in front of both neighbouring beams by more than the gap:
       each neighbour is a hit farther away (a return beyond ``max_range_m`` counts) or
       a far (no-return) beam, which stands at the scan's ``range_max`` — a surface
       ending within the gap of that limit may go on unseen and is no object. A segment
       at the scan edge, or whose neighbour is hidden by too many unknown beams, is
       rejected (its extent is unknown).
    3. Diameter: the segment's first to last beam and its two neighbours bound the
       object's angular extent, hence its diameter (:func:`diameter_bounds`); the rod
       diameter must lie within ``diameter_tolerance_m`` of those bounds. A segment
       whose mean range is beyond ``max_range_m`` is not reported.
    4. Wall ends: a surface seen below λ breaks into short segments whose nearest one
       (at the wall's end) stands in front of both neighbours; a candidate whose edge
       point and the next two hits on a side are collinear (the middle one within
       ``cluster_line_tolerance_m`` of the line, along its beam, :func:`_on_line`)
       continues a line and is rejected.
    5. Centre at the mean bearing, mean range + depth to the centre (:func:`_rod_centres`;
       known radius — a free circle fit is unstable on 1-6 points); the diameter
       estimate within the bounds from :func:`rod_diameters`.

    Limits: a rod closer than the gap (5 cm + 5.3 % of the range by default) to the
    surface behind it merges with that surface and is not reported; beyond ~5.7 m a
    0.5° scan hits a 5 cm rod with one beam at most, so the centre's lateral error is
    uniform over ±R there (RMS R/√3 ≈ 1.4 cm) whatever the estimator. An object hit by
    one beam can be up to about 2·r·Δφ wide (21 cm at 6 m at 1°): only from two beams on
    (D_min ≈ r·Δφ) can a bigger object be told from a rod.
    """
    if base.IMPLEMENTATION == "compiled":
        return _compiled_cluster_rods(ranges, angle_min, angle_increment, cfg, scan_range_min,
                                      scan_range_max)
    r, hit, far, far_range, report_max = _prepare(ranges, angle_min, angle_increment, cfg,
                                                  scan_range_min, scan_range_max)
    ratio = breakpoint_ratio(angle_increment, cfg.cluster_breakpoint_angle_rad)
    known = hit | far
    n = r.size
    m = int(np.count_nonzero(known))
    if m < 3 or not hit.any():
        return _no_rods()
    # Compressed, padded arrays: index 1..m are the known beams; the pads at 0 and m+1
    # are "nearer than anything", so a segment at the scan edge fails the front test.
    kp = np.empty(m + 2, dtype=np.intp)
    rp = np.empty(m + 2)
    hp = np.zeros(m + 2, dtype=bool)
    if m == n:  # no unknown beams (the usual case)
        kp[1:-1] = np.arange(n)
        np.minimum(r, far_range, out=rp[1:-1])  # far beams stand at the scan's limit
        hp[1:-1] = hit
    else:
        kidx = np.flatnonzero(known)
        kp[1:-1] = kidx
        np.minimum(r[kidx], far_range, out=rp[1:-1])
        hp[1:-1] = hit[kidx]
    kp[0], kp[-1] = kp[1] - 1, kp[-2] + 1
    rp[0] = rp[-1] = -1.0
    # 1. segmentation (pair j joins padded beams j and j+1)
    step = rp[1:] - rp[:-1]
    gap = np.minimum(rp[1:], rp[:-1])
    gap *= ratio
    gap += cfg.cluster_gap_m
    gap[0] = gap[-1] = math.inf  # the pads: never in front of anything
    cut = np.abs(step) > gap
    cut |= ~hp[1:]
    cut |= ~hp[:-1]
    if m < n:
        cut |= (kp[1:] - kp[:-1]) > cfg.max_skipped_beams + 1
    s = np.flatnonzero(hp[1:-1] & cut[:-1]) + 1  # segment starts (padded indices)
    e = np.flatnonzero(hp[1:-1] & cut[1:]) + 1  # segment ends
    # 2. in front of both neighbours by more than the gap: for a hit neighbour the same as
    # being cut from it; a far one stands at the scan's limit, so a surface ending just
    # short of the limit (it may go on unseen) is not an object in front of "nothing"
    ok = step[s - 1] < -gap[s - 1]
    ok &= step[e] > gap[e]
    if m < n:  # the neighbour must not hide behind too many unknown beams
        ok &= (kp[s] - kp[s - 1] <= cfg.max_skipped_beams + 1)
        ok &= (kp[e + 1] - kp[e] <= cfg.max_skipped_beams + 1)
    s, e = s[ok], e[ok]
    if s.size == 0:
        return _no_rods()
    # 3. diameter bounds from the extent between the edge beams and between the neighbours
    ks, ke = kp[s], kp[e]
    outer = kp[e + 1] - kp[s - 1]
    r_mean = _segment_means(rp, s, e)
    d_lo, d_hi = diameter_bounds(r_mean, (ke - ks) * angle_increment, outer * angle_increment)
    ok = _is_rod(d_lo, d_hi, cfg)
    ok &= r_mean <= report_max
    # 4. wall ends: is the hit beyond each edge on the line through its two neighbours?
    if cfg.cluster_line_tolerance_m > 0.0:
        wall = _on_line(rp, hp, kp, angle_increment, cfg.cluster_line_tolerance_m,
                        np.concatenate((e + 1, s - 1)))
        ok &= ~(wall[:s.size] | wall[s.size:])
    if not ok.all():
        s, e, ks, ke, outer, r_mean = s[ok], e[ok], ks[ok], ke[ok], outer[ok], r_mean[ok]
        d_lo, d_hi = d_lo[ok], d_hi[ok]
        if s.size == 0:
            return _no_rods()
    # 5. centres; spacing at a lone beam: half its neighbours' span (unknown beams skipped)
    count = e - s + 1
    points = _rod_centres(r_mean, count, angle_min + (0.5 * angle_increment) * (ks + ke),
                          (0.5 * angle_increment) * outer, cfg.rod_radius_m)

    def hits() -> tuple[FloatArray, FloatArray]:
        return _segment_hits(s, e, rp, kp, angle_min, angle_increment)

    return Rods(points, d_lo, d_hi, count.astype(np.intp), r_mean,
                (0.5 * angle_increment) * (ke - ks + outer), hits, cfg.range_sigma_m)


def _on_line(rp: FloatArray, hp: npt.NDArray[np.bool_], kp: IntArray, angle_increment: float,
             tol_m: float, j: IntArray) -> npt.NDArray[np.bool_]:
    """For padded beams j: hits j-1, j, j+1 are collinear within ``tol_m`` along beam j.

    A line not through the origin is 1/r(θ) = A·cos(θ - θ0), so from beams j-1 and j+1
    the line's range at θ_j is 1/r_L = (sin(θ_{j+1}-θ_j)/r_{j-1} + sin(θ_j-θ_{j-1})/r_{j+1})
    / sin(θ_{j+1}-θ_{j-1}) (= (1/r_{j-1} + 1/r_{j+1}) / (2·cos Δφ) for equal spacing).
    The residual r_j - r_L = r_j·r_L·(1/r_L - 1/r_j) ~ r_j²·(1/r_L - 1/r_j) is measured
    along the beam, where the range noise is: a grazing wall gives ~sigma, a rod
    standing Δ in front of a wall about Δ/2. Requires 1 <= j <= len - 2.
    """
    jl, jr = j - 1, j + 1
    r0, r1, r2 = rp[jl], rp[j], rp[jr]
    dl, dr = kp[j] - kp[jl], kp[jr] - kp[j]
    if np.all(dl == 1) and np.all(dr == 1):
        inv_line = (1.0 / r0 + 1.0 / r2) * (0.5 / math.cos(angle_increment))
    else:
        inv_line = ((np.sin(dr * angle_increment) / r0 + np.sin(dl * angle_increment) / r2)
                    / np.sin((dl + dr) * angle_increment))
    resid = np.abs(inv_line - 1.0 / r1) * (r1 * r1)
    return (resid <= tol_m) & hp[jl] & hp[j] & hp[jr]


# --- the compiled path (_detector_c.c) -------------------------------------------------
def _compiled_spike_rods(ranges: npt.ArrayLike, angle_min: float, angle_increment: float,
                         cfg: DetectorConfig, scan_range_min: float | None,
                         scan_range_max: float | None) -> Rods:
    """:func:`spike_rods` by ``_detector_c.spike``."""
    r, lo, hi = _limits(ranges, angle_min, angle_increment, cfg, scan_range_min,
                        scan_range_max)
    a_min, a_inc, tol = float(angle_min), float(angle_increment), cfg.diameter_tolerance_m
    points, d_lo, d_hi, count, r_mean, middle, a, b, rr, hit = compiled_detector().spike(
        as_f64(r), lo, min(hi, _MAX_FLOAT), min(hi, _FAR_M), min(cfg.max_range_m, hi),
        cfg.spike_one_side_threshold_m, cfg.spike_threshold_m, cfg.spike_merge_gap_m,
        cfg.max_skipped_beams, a_min, a_inc, cfg.rod_diameter_m + tol,
        cfg.rod_diameter_m - tol, cfg.rod_radius_m)
    if points.shape[0] == 0:
        return _no_rods()

    def hits() -> tuple[FloatArray, FloatArray]:
        # only the runs' hits: every beam of a run is one when no beam is unknown
        return _run_hits(a, b, rr, hit, a_min, a_inc)

    return Rods(points, d_lo, d_hi, count, r_mean, middle, hits, cfg.range_sigma_m)


def _compiled_cluster_rods(ranges: npt.ArrayLike, angle_min: float, angle_increment: float,
                           cfg: DetectorConfig, scan_range_min: float | None,
                           scan_range_max: float | None) -> Rods:
    """:func:`cluster_rods` by ``_detector_c.cluster``."""
    r, lo, hi = _limits(ranges, angle_min, angle_increment, cfg, scan_range_min,
                        scan_range_max)
    ratio = breakpoint_ratio(angle_increment, cfg.cluster_breakpoint_angle_rad)
    a_min, a_inc, tol = float(angle_min), float(angle_increment), cfg.diameter_tolerance_m
    points, d_lo, d_hi, count, r_mean, middle, s, e, rp, kp = compiled_detector().cluster(
        as_f64(r), lo, min(hi, _MAX_FLOAT), min(hi, _FAR_M), min(cfg.max_range_m, hi),
        ratio, cfg.cluster_gap_m, cfg.max_skipped_beams, cfg.cluster_line_tolerance_m,
        a_min, a_inc, cfg.rod_diameter_m + tol, cfg.rod_diameter_m - tol, cfg.rod_radius_m)
    if points.shape[0] == 0:
        return _no_rods()

    def hits() -> tuple[FloatArray, FloatArray]:
        return _segment_hits(s, e, rp, kp, a_min, a_inc)

    return Rods(points, d_lo, d_hi, count, r_mean, middle, hits, cfg.range_sigma_m)


def _hit_points(rods: Rods) -> tuple[FloatArray, FloatArray]:
    """The scan-frame (x, y) [m] of the beams that hit the rods."""
    r, b = rods.hits()
    return r * np.cos(b), r * np.sin(b)


Detector = Callable[..., Rods]
METHODS: dict[str, Detector] = {"cluster": cluster_rods, "spike": spike_rods}


def detect_rods(ranges: npt.ArrayLike, angle_min: float, angle_increment: float,
                cfg: DetectorConfig, *, scan_range_min: float | None = None,
                scan_range_max: float | None = None) -> Rods:
    """Rods (centres in the scan frame, diameters) with ``cfg.method``.

    ``scan_range_min/max`` (the message's limits, optional) narrow the configured ones.
    Raises :class:`ScanError` for an unusable scan (non-1-D ranges, non-finite
    angle_min, increment not finite and > 0 or not below the breakpoint angle, span over
    a full turn); an empty or all-invalid scan gives no rods.
    """
    return METHODS[cfg.method](ranges, angle_min, angle_increment, cfg,
                               scan_range_min=scan_range_min, scan_range_max=scan_range_max)


def detect_landmarks(ranges: npt.ArrayLike, angle_min: float, angle_increment: float,
                     cfg: DetectorConfig, *, scan_range_min: float | None = None,
                     scan_range_max: float | None = None) -> FloatArray:
    """Rod centres (N, 2) [m] in the scan frame with ``cfg.method`` (:func:`detect_rods`)."""
    return detect_rods(ranges, angle_min, angle_increment, cfg, scan_range_min=scan_range_min,
                       scan_range_max=scan_range_max).points
