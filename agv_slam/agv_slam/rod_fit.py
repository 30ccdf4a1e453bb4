"""The diameter of a rod from the laser beams that hit it: hard bounds from their angular
extent, an estimate within them that fuses the extent and a circle fit (numpy, or
``_detector_c``'s identical code as :mod:`agv_slam.detector_base` selects); no rclpy.

Design notes: ``docs/design.md`` (detector.py).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from agv_slam import detector_base as base
from agv_slam.detector_base import as_f64, as_intp, compiled_detector

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
RealArray = npt.NDArray[np.floating[Any]]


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
    if base.IMPLEMENTATION == "compiled":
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
    if base.IMPLEMENTATION == "compiled":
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


def _compiled_fit_circles(x: FloatArray, y: FloatArray, counts: IntArray
                          ) -> tuple[FloatArray, FloatArray, FloatArray,
                                     npt.NDArray[np.bool_]] | None:
    """:func:`fit_circles` by ``_detector_c.fit_circles`` (None: a count below 1, which
    only the numpy code takes)."""
    out = compiled_detector().fit_circles(as_f64(x), as_f64(y), as_intp(counts))
    return out


def _compiled_rod_diameters(x: FloatArray, y: FloatArray, counts: IntArray,
                            r_mean: FloatArray, d_lo: FloatArray, d_hi: FloatArray,
                            middle_extent_rad: RealArray, range_sigma_m: float
                            ) -> tuple[FloatArray, FloatArray] | None:
    """:func:`rod_diameters` by ``_detector_c.rod_diameters`` (None: a count below 1)."""
    out = compiled_detector().rod_diameters(as_f64(x), as_f64(y), as_intp(counts), as_f64(r_mean),
                             as_f64(d_lo), as_f64(d_hi), as_f64(middle_extent_rad),
                             4.0 * range_sigma_m ** 2)
    return out
