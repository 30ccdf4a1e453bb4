"""Pole-landmark detection in one 2D laser scan: numpy (the reference) and a C extension
(``_detector_c.c``) that gives identical results; no rclpy.

Design notes: ``docs/design.md`` (detector.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, NamedTuple, Protocol

import numpy as np
import numpy.typing as npt

from agv_msgs_py.config import ConfigError, param, validate_fields
from agv_msgs_py.diagnostics import DiagnosticsConfig
from agv_msgs_py.robot import LASER_MIN_RANGE_M, LASER_RANGE_SIGMA_M, ROD_DIAMETER_M
from agv_msgs_py.robot_description import RobotDescription
from agv_slam.errors import AgvSlamError
from agv_slam.kernels import implementation_from_env, load_extension

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
RealArray = npt.NDArray[np.floating[Any]]

#: Largest scan span accepted [rad] (a full turn plus rounding).
MAX_SCAN_SPAN_RAD = 2.0 * math.pi + 1e-6

#: Environment variable that picks the implementation of spike_rods, cluster_rods,
#: fit_circles and rod_diameters when this module is imported: "compiled" runs the C
#: extension _detector_c (built by make build), "pure" the numpy code here; both give
#: identical results (agv_slam/test/test_detector_compiled.py).
IMPLEMENTATION_ENV = "AGV_DETECTOR_IMPL"
#: The implementation in use (read at each call: tests set it to compare the two).
IMPLEMENTATION = implementation_from_env(IMPLEMENTATION_ENV)


class ScanError(AgvSlamError, ValueError):
    """A scan is inconsistent (angles vs ranges, bad increment ...).

    ``cause`` is a short stable key (for per-cause throttled warnings).
    """

    def __init__(self, cause: str, message: str) -> None:
        super().__init__(message)
        self.cause = cause


@dataclass(frozen=True)
class DetectorConfig:
    """Parameters of the ``landmark_detector`` node and of the offline replay."""

    method: str = param("cluster", "Detector: 'cluster' (segments, shape tests) or 'spike' "
                        "(the paper's range-spike rule)", choices=("cluster", "spike"))
    rod_diameter_m: float = param(ROD_DIAMETER_M, "Diameter of the landmark rods [m]",
                                  min=0.005, max=1.0)
    min_range_m: float = param(LASER_MIN_RANGE_M, "Beams shorter than this are ignored [m]",
                               min=0.0, max=100.0)
    max_range_m: float = param(8.0, "Rods farther than this are not reported [m]; longer "
                               "returns still bound the objects in front of them",
                               min=0.1, max=100.0)
    # The robot description (robot.* parameters); scans not in robot.laser_frame are skipped.
    robot: RobotDescription = field(default_factory=RobotDescription)
    diagnostics: DiagnosticsConfig = field(default_factory=DiagnosticsConfig)
    range_sigma_m: float = param(LASER_RANGE_SIGMA_M, "Range noise sigma of the laser [m]: "
                                 "weighs the circle fit against the angular extent in the "
                                 "reported rod diameters", min=0.0, max=1.0)
    diameter_tolerance_m: float = param(
        0.005, "Both methods: an object is a rod when rod_diameter_m lies within this of the "
        "diameter bounds its beams allow (angular extent and range: diameter_bounds); "
        "covers what a ray model lacks (beam width, mixed edge returns, rods off size) [m]",
        min=0.0, max=1.0)
    spike_threshold_m: float = param(0.5, "spike: (r[i-1]-r[i]) + (r[i+1]-r[i]) above this "
                                     "marks beam i [m]", min=0.0, max=100.0)
    spike_one_side_threshold_m: float = param(0.3, "spike: one side alone above this marks "
                                              "beam i [m]", min=0.0, max=100.0)
    spike_merge_gap_m: float = param(0.1, "spike: adjacent beams closer in range than this "
                                     "belong to the same object [m]", min=0.0, max=10.0)
    cluster_gap_m: float = param(0.05, "cluster: range-independent part of the segmentation "
                                 "gap (noise allowance, ~3·sqrt(2)·sigma) [m]", min=0.0, max=10.0)
    cluster_breakpoint_angle_rad: float = param(
        math.radians(10.0), "cluster: adaptive breakpoint angle lambda; the gap grows as "
        "r·sin(inc)/sin(lambda-inc), so surfaces seen at more than lambda stay one segment "
        "[rad]", min=0.02, max=1.5)
    max_skipped_beams: int = param(1, "Unknown beams (NaN, below min range) bridged inside a "
                                   "rod and, in cluster mode, between a segment and its "
                                   "neighbour", min=0, max=10)
    cluster_line_tolerance_m: float = param(0.03, "cluster: a candidate whose edge point continues "
                                            "the line of the next two points within this is a "
                                            "wall end, not a rod [m] (0 disables)",
                                            min=0.0, max=1.0)

    def __post_init__(self) -> None:
        validate_fields(self)
        if self.min_range_m >= self.max_range_m:
            raise ConfigError("min_range_m", f"must be below max_range_m ({self.max_range_m})")
        if self.spike_one_side_threshold_m > self.spike_threshold_m:
            raise ConfigError("spike_one_side_threshold_m",
                              f"must not exceed spike_threshold_m ({self.spike_threshold_m})")
        if 2.0 * self.spike_merge_gap_m >= self.spike_threshold_m or \
                self.spike_merge_gap_m >= self.spike_one_side_threshold_m:
            raise ConfigError("spike_merge_gap_m", "must be below spike_one_side_threshold_m "
                              "and half of spike_threshold_m (a rod's own beams must not spike)")

    @property
    def rod_radius_m(self) -> float:
        """Rod radius R [m]."""
        return 0.5 * self.rod_diameter_m


# --- input checks ----------------------------------------------------------------------
def validate_scan(n_ranges: int, angle_min: float, angle_max: float,
                  angle_increment: float) -> None:
    """Check a scan's angle fields against its number of ranges; raise :class:`ScanError`.

    ROS ``LaserScan``: beam i is at ``angle_min + i·angle_increment`` and the last one at
    ``angle_max``, so ``n = (angle_max - angle_min)/angle_increment + 1`` (±0.5 beam for
    float32 rounding).
    """
    if not (math.isfinite(angle_min) and math.isfinite(angle_max)):
        raise ScanError("bad_angles", f"non-finite angle_min/angle_max ({angle_min}, {angle_max})")
    check_increment(angle_increment, n_ranges)
    if n_ranges == 0:
        raise ScanError("empty_scan", "scan has no ranges")
    steps = (angle_max - angle_min) / angle_increment
    if abs(steps - (n_ranges - 1)) > 0.5:
        raise ScanError("beam_count_mismatch",
                        f"{n_ranges} ranges but angle_min/max/increment imply "
                        f"{round(steps) + 1} beams")


def check_increment(angle_increment: float, n_ranges: int) -> None:
    """Raise :class:`ScanError` unless the increment is finite, > 0 and the span ≤ 2π."""
    if not (math.isfinite(angle_increment) and angle_increment > 0.0):
        raise ScanError("bad_increment", f"angle_increment must be finite and > 0, "
                        f"got {angle_increment}")
    if (n_ranges - 1) * angle_increment > MAX_SCAN_SPAN_RAD:
        raise ScanError("bad_increment", f"{n_ranges} beams of {angle_increment} rad span more "
                        "than a full turn")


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


#: Fewest beams on an object for a circle fit (two points carry no curvature).
MIN_FIT_BEAMS = 3
#: Gauss-Newton iterations of the geometric circle fit (from the algebraic one).
_FIT_ITERATIONS = 2


def diameter_bounds(r_mean: RealArray, extent_min_rad: RealArray, extent_max_rad: RealArray
                    ) -> tuple[FloatArray, FloatArray]:
    """Hard bounds (D_min, D_max) [m] on the diameter of a circle seen by a laser.

    A circle of diameter D, centre at distance c, subtends α = 2·asin(D / 2c). A laser
    sees only its front half, between ranges c - D/2 and sqrt(c² - D²/4) < c, so the
    mean range r̄ of the beams that hit it satisfies r̄ < c <= r̄ + D/2. Those beams span
    ``extent_min_rad`` = (last - first)·Δφ <= α and the neighbouring beams that passed
    it bound α < ``extent_max_rad``. With D = 2c·sin(α/2):

        D > 2·r̄·sin(α_min/2),     D < 2·r̄·s / (1 - s),  s = sin(α_max/2)

    (the upper one from c <= r̄ + D/2; +inf for α_max >= π or an unbounded side). One
    beam gives D_min = 0; two beams at range r and spacing Δφ give D_min ≈ r·Δφ.
    """
    r = np.asarray(r_mean, dtype=float)
    lo = 2.0 * r * np.sin(0.5 * np.minimum(np.asarray(extent_min_rad, dtype=float), math.pi))
    s_hi = np.sin(0.5 * np.minimum(np.asarray(extent_max_rad, dtype=float), math.pi))
    hi = np.where(s_hi < 1.0, 2.0 * r * s_hi / np.maximum(1.0 - s_hi, 1e-12), math.inf)
    return lo, hi


def diameter_from_extent(r_mean: RealArray, extent_rad: RealArray) -> FloatArray:
    """Diameter [m] of the circle subtending ``extent_rad`` whose hits average ``r_mean``.

    Beams at lateral offsets uniform on [-R, R] meet the surface π·R/4 in front of the
    centre on average (see :func:`_rod_centres`), so c = r̄ + π·D/8 and
    D = 2c·sin(α/2) = 2·r̄·s / (1 - π·s/4), s = sin(α/2).
    """
    s_a = np.sin(0.5 * np.minimum(np.asarray(extent_rad, dtype=float), math.pi))
    return np.asarray(2.0 * np.asarray(r_mean, dtype=float) * s_a / (1.0 - 0.25 * math.pi * s_a))


def fit_circles(x: FloatArray, y: FloatArray, counts: IntArray
                ) -> tuple[FloatArray, FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """Circle per group of points: centres (n, 2), radii ρ (n,) [m], var(ρ)/σ², validity.

    Group j is the ``counts[j]`` (>= 1) points after those of the groups before it.
    Algebraic fit (Kåsa: least squares of x² + y² - 2ax - 2by - c, centred on the group's
    mean point so that c = mean(x² + y²) and (a, b) solve a 2×2 system), then
    ``_FIT_ITERATIONS`` damped Gauss-Newton steps of the geometric fit min Σ (d_i - ρ)²,
    d_i = |p_i - (a, b)|, with the radius eliminated (ρ = mean d_i for a given centre).
    var(ρ)/σ² is the (ρ, ρ) entry of (JᵀJ)⁻¹ at the solution, J the Jacobian of the
    residuals in (a, b, ρ): points with noise σ along the normal give var(ρ) ≈ σ²·that.
    Invalid (mask False): fewer than ``MIN_FIT_BEAMS`` points, (nearly) collinear points
    (radius over 1000 times their spread), a non-finite result.
    """
    if IMPLEMENTATION == "compiled":
        compiled = _compiled_fit_circles(x, y, counts)
        if compiled is not None:
            return compiled
    starts = np.cumsum(counts) - counts
    n = counts.astype(float)

    def sums(*cols: FloatArray) -> FloatArray:
        return np.asarray(np.add.reduceat(np.stack(cols), starts, axis=1))

    xm, ym = sums(x, y) / n
    u, v = x - np.repeat(xm, counts), y - np.repeat(ym, counts)
    z = u * u + v * v
    suu, svv, suv, suz, svz = sums(u * u, v * v, u * v, u * z, v * z)
    det = suu * svv - suv * suv
    scale = (suu + svv) ** 2
    ok = (counts >= MIN_FIT_BEAMS) & (scale > 0.0) & (det > 1e-9 * scale)
    det = np.where(ok, det, 1.0)
    a = 0.5 * (svv * suz - suv * svz) / det
    b = 0.5 * (suu * svz - suv * suz) / det
    for it in range(_FIT_ITERATIONS + 1):
        du, dv = u - np.repeat(a, counts), v - np.repeat(b, counts)
        d = np.maximum(np.hypot(du, dv), 1e-12)
        cu, cv = du / d, dv / d  # -∂d/∂a, -∂d/∂b
        s_d, s_u, s_v, s_uu, s_vv, s_uv, s_ud, s_vd = sums(d, cu, cv, cu * cu, cv * cv,
                                                           cu * cv, cu * d, cv * d)
        # with ρ eliminated: J = -(c - mean c), e = d - mean d, and JᵀJ δ = -Jᵀe
        m11 = s_uu - s_u * s_u / n
        m22 = s_vv - s_v * s_v / n
        m12 = s_uv - s_u * s_v / n
        det_gn = m11 * m22 - m12 * m12
        if it == _FIT_ITERATIONS:
            break
        g1, g2 = s_ud - s_u * s_d / n, s_vd - s_v * s_d / n
        m11, m22 = m11 * (1.0 + 1e-3), m22 * (1.0 + 1e-3)  # Levenberg-Marquardt damping
        det_damped = m11 * m22 - m12 * m12
        good = ok & (det_damped > 0.0)
        det_damped = np.where(good, det_damped, 1.0)
        a = a + np.where(good, (m22 * g1 - m12 * g2) / det_damped, 0.0)
        b = b + np.where(good, (m11 * g2 - m12 * g1) / det_damped, 0.0)
    rho = s_d / n
    # (JᵀJ)⁻¹[ρ, ρ] = det(A) / det(JᵀJ), A its (a, b) block; det(JᵀJ) = n·det_gn (Schur)
    ok &= det_gn > 1e-18  # dimensionless (sums of unit vectors): a measurable curvature
    var_factor = (s_uu * s_vv - s_uv * s_uv) / (n * np.where(ok, det_gn, 1.0))
    centre = np.column_stack([a + xm, b + ym])
    ok &= np.isfinite(centre).all(axis=1) & np.isfinite(rho) & np.isfinite(var_factor)
    ok &= rho < 1e3 * np.sqrt((suu + svv) / n)  # a nearly straight run: no curvature
    return centre, rho, var_factor, ok


def rod_diameters(x: FloatArray, y: FloatArray, counts: IntArray, r_mean: FloatArray,
                  d_lo: FloatArray, d_hi: FloatArray, middle_extent_rad: RealArray,
                  range_sigma_m: float) -> tuple[FloatArray, FloatArray]:
    """Diameter estimates and their standard deviations [m] of objects within their bounds.

    ``x, y`` are the hit points (scan frame) of the objects, object j's ``counts[j]``
    after those of the objects before it; ``d_lo, d_hi`` from :func:`diameter_bounds`.
    Two estimates, weighed by their inverse variances:

    * the extent: the diameter of the middle extent (:func:`diameter_from_extent` of
      ``middle_extent_rad``), uniform over the bounds, variance (D_max - D_min)²/12;
    * for objects hit by at least ``MIN_FIT_BEAMS`` beams whose fitted centre lies
      behind their points (a circle seen from the front; not a flat or concave fit): the
      geometric circle fit (:func:`fit_circles`) clipped to the bounds, variance
      4·σ²·var(ρ)/σ² with σ = ``range_sigma_m``.

    The fit wins on wide objects and clean ranges, the extent wherever the range noise
    is comparable to the sagitta (a 5 cm rod: the extent alone is about twice as
    accurate at σ = 1 cm). The result stays within the bounds.
    """
    if IMPLEMENTATION == "compiled":
        compiled = _compiled_rod_diameters(x, y, counts, r_mean, d_lo, d_hi,
                                           middle_extent_rad, range_sigma_m)
        if compiled is not None:
            return compiled
    est = diameter_from_extent(r_mean, middle_extent_rad)
    var = np.square(d_hi - d_lo) / 12.0  # inf when a side is open
    fit = counts >= MIN_FIT_BEAMS
    if fit.any():
        on = np.repeat(fit, counts)
        centre, rho, factor, ok = fit_circles(x[on], y[on], counts[fit])
        ok &= np.hypot(centre[:, 0], centre[:, 1]) > r_mean[fit]  # centre behind the points
        d_fit = np.clip(2.0 * rho, d_lo[fit], d_hi[fit])
        var_fit = np.where(ok, 4.0 * range_sigma_m ** 2 * factor, math.inf)
        var_ext = var[fit]
        w_fit = np.where(var_fit < var_ext, 1.0, 0.0)  # one of them infinite or zero
        both = np.isfinite(var_fit) & np.isfinite(var_ext) & (var_fit > 0.0) & (var_ext > 0.0)
        if both.any():
            w_fit[both] = var_ext[both] / (var_ext[both] + var_fit[both])
        est[fit] = w_fit * d_fit + (1.0 - w_fit) * est[fit]
        # the product where both are finite and positive (elsewhere inf x 0 is not taken)
        fused = (np.where(both, var_ext, 1.0) * np.where(both, var_fit, 1.0)
                 / np.where(both, var_ext + var_fit, 1.0))
        var[fit] = np.where(both, fused, np.minimum(var_fit, var_ext))
    return np.asarray(np.clip(est, d_lo, d_hi)), np.sqrt(var)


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
    if IMPLEMENTATION == "compiled":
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
    if IMPLEMENTATION == "compiled":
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
def _c() -> Any:
    """``agv_slam._detector_c``, built by ``make build`` (setup.py's ext_modules)."""
    return load_extension("_detector_c", IMPLEMENTATION_ENV)


def _c_f64(a: npt.ArrayLike) -> FloatArray:
    """``a`` as the 1-D float64 C-contiguous array the compiled code reads."""
    return np.ascontiguousarray(a, dtype=np.float64)


def _c_intp(a: npt.ArrayLike) -> IntArray:
    """``a`` as the 1-D intp C-contiguous array the compiled code reads."""
    return np.ascontiguousarray(a, dtype=np.intp)


def _compiled_spike_rods(ranges: npt.ArrayLike, angle_min: float, angle_increment: float,
                         cfg: DetectorConfig, scan_range_min: float | None,
                         scan_range_max: float | None) -> Rods:
    """:func:`spike_rods` by ``_detector_c.spike``."""
    r, lo, hi = _limits(ranges, angle_min, angle_increment, cfg, scan_range_min,
                        scan_range_max)
    a_min, a_inc, tol = float(angle_min), float(angle_increment), cfg.diameter_tolerance_m
    points, d_lo, d_hi, count, r_mean, middle, a, b, rr, hit = _c().spike(
        _c_f64(r), lo, min(hi, _MAX_FLOAT), min(hi, _FAR_M), min(cfg.max_range_m, hi),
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
    points, d_lo, d_hi, count, r_mean, middle, s, e, rp, kp = _c().cluster(
        _c_f64(r), lo, min(hi, _MAX_FLOAT), min(hi, _FAR_M), min(cfg.max_range_m, hi),
        ratio, cfg.cluster_gap_m, cfg.max_skipped_beams, cfg.cluster_line_tolerance_m,
        a_min, a_inc, cfg.rod_diameter_m + tol, cfg.rod_diameter_m - tol, cfg.rod_radius_m)
    if points.shape[0] == 0:
        return _no_rods()

    def hits() -> tuple[FloatArray, FloatArray]:
        return _segment_hits(s, e, rp, kp, a_min, a_inc)

    return Rods(points, d_lo, d_hi, count, r_mean, middle, hits, cfg.range_sigma_m)


def _compiled_fit_circles(x: FloatArray, y: FloatArray, counts: IntArray
                          ) -> tuple[FloatArray, FloatArray, FloatArray,
                                     npt.NDArray[np.bool_]] | None:
    """:func:`fit_circles` by ``_detector_c.fit_circles`` (None: a count below 1, which
    only the numpy code takes)."""
    out = _c().fit_circles(_c_f64(x), _c_f64(y), _c_intp(counts))
    return out


def _compiled_rod_diameters(x: FloatArray, y: FloatArray, counts: IntArray,
                            r_mean: FloatArray, d_lo: FloatArray, d_hi: FloatArray,
                            middle_extent_rad: RealArray, range_sigma_m: float
                            ) -> tuple[FloatArray, FloatArray] | None:
    """:func:`rod_diameters` by ``_detector_c.rod_diameters`` (None: a count below 1)."""
    out = _c().rod_diameters(_c_f64(x), _c_f64(y), _c_intp(counts), _c_f64(r_mean),
                             _c_f64(d_lo), _c_f64(d_hi), _c_f64(middle_extent_rad),
                             4.0 * range_sigma_m ** 2)
    return out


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


# --- the scan entry point of landmark_detector and slam_offline -------------------------
#: Ignored beams worth a warning: cause → what they are.
BEAM_PROBLEMS = {
    "nan_beams": "NaN ranges",
    "negative_beams": "negative finite ranges",
    "over_range_beams": "finite ranges above range_max",
}


def beam_problems(ranges: npt.ArrayLike, range_max: float) -> dict[str, int]:
    """Counts of ignored beams worth a warning, by cause (:data:`BEAM_PROBLEMS`; empty if none).

    ±inf are REP 117 values (no return / too close) and below-range_min returns are
    plausible, so they are not reported; NaN, negative finite values and finite values
    above the scan's ``range_max`` mean a driver or a bag is off.
    """
    r = np.asarray(ranges)
    finite = np.isfinite(r)
    counts = {
        "nan_beams": int(r.size - np.count_nonzero(finite | np.isinf(r))),
        "negative_beams": int(np.count_nonzero(finite & (r < 0.0))),
    }
    if math.isfinite(range_max):
        counts["over_range_beams"] = int(np.count_nonzero(finite & (r > range_max)))
    return {k: v for k, v in counts.items() if v}


class ScanDetection(NamedTuple):
    """What :func:`landmarks_in_scan` found in one usable scan."""

    rods: Rods  # rod centres [m] in the scan frame, by bearing, and their diameters
    ranges: npt.NDArray[Any]  # the scan's ranges, as given
    range_max: float  # the scan's own range_max [m]

    @property
    def points(self) -> FloatArray:
        """(N, 2) rod centres [m] in the scan frame."""
        return self.rods.points

    @property
    def problems(self) -> dict[str, int]:
        """:func:`beam_problems` of the scan (counted when asked: the node warns, the replay
        does not)."""
        return beam_problems(self.ranges, self.range_max)


class _FrameOf(Protocol):
    @property
    def frame_id(self) -> str: ...


class LaserScanFields(Protocol):
    """The LaserScan fields the detector reads: a ``sensor_msgs/LaserScan`` message, or
    ``agv_msgs_py.cdr.CdrLaserScan`` decoded from its bytes."""

    @property
    def header(self) -> _FrameOf: ...
    @property
    def angle_min(self) -> float: ...
    @property
    def angle_max(self) -> float: ...
    @property
    def angle_increment(self) -> float: ...
    @property
    def range_min(self) -> float: ...
    @property
    def range_max(self) -> float: ...
    @property
    def ranges(self) -> Any: ...  # float32 sequence (array.array or numpy: no copy)


def landmarks_in_scan(scan: LaserScanFields, cfg: DetectorConfig) -> ScanDetection:
    """Rod centres of one LaserScan with ``cfg.method``: the rule of ``landmark_detector``
    and ``slam_offline``.

    Raises :class:`ScanError` (``cause`` = wrong_frame, empty_scan, bad_angles,
    bad_increment, beam_count_mismatch, bad_ranges) for a scan that cannot be used: a
    ``header.frame_id`` other than ``cfg.robot.laser_frame`` ('' accepts any; consumers place
    detections with the configured laser mount), angle fields that do not fit the ranges
    (:func:`validate_scan`). The scan's ``range_min``/``range_max`` narrow the configured
    limits when they are sane (finite, 0 <= min < max).
    """
    frame_id = scan.header.frame_id
    laser_frame = cfg.robot.laser_frame_id
    if laser_frame and frame_id != laser_frame:
        raise ScanError("wrong_frame", f"scan frame_id '{frame_id}' is not robot.laser_frame "
                        f"'{laser_frame}' (set robot.laser_frame, '' accepts any)")
    r = np.asarray(scan.ranges, dtype=np.float32)
    a_min, a_inc = float(scan.angle_min), float(scan.angle_increment)
    validate_scan(r.size, a_min, float(scan.angle_max), a_inc)
    lo, hi = float(scan.range_min), float(scan.range_max)
    sane = math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo < hi
    rods = detect_rods(r, a_min, a_inc, cfg, scan_range_min=lo if sane else None,
                       scan_range_max=hi if sane else None)
    return ScanDetection(rods, r, hi)
