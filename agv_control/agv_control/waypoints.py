"""Waypoint trajectories: a C² spline through (x, y) points and a limit-respecting timing.

Design notes: ``docs/design.md`` (waypoints.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import numpy.typing as npt

from agv_control.paths import ParametricPath, TrajectoryError

FloatArray = npt.NDArray[np.float64]


# --- input ---------------------------------------------------------------------------------
def waypoints_from_flat(values: Sequence[float]) -> FloatArray:
    """``[x0, y0, x1, y1, ...]`` → (N, 2) array."""
    arr = np.asarray(list(values), dtype=float)
    if arr.size % 2:
        raise TrajectoryError("waypoints", f"needs an even number of values (x, y pairs), "
                                           f"got {arr.size}")
    return arr.reshape(-1, 2)


def load_waypoints(path: str | FsPath) -> FloatArray:
    """(N, 2) waypoints from a CSV or YAML file (format in docs/design.md)."""
    p = FsPath(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise TrajectoryError("waypoints_file", f"cannot read {p}: {exc.strerror}") from exc
    if p.suffix.lower() in (".yaml", ".yml"):
        import yaml

        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise TrajectoryError("waypoints_file", f"{p} is not valid YAML: {exc}") from exc
        pts = doc.get("waypoints") if isinstance(doc, Mapping) else doc
        try:
            arr = np.asarray(pts, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TrajectoryError("waypoints_file", f"{p}: waypoints must be [x, y] pairs") from exc
    else:
        rows = []
        for n, line in enumerate(text.splitlines(), start=1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            fields = [f.strip() for f in line.replace(";", ",").split(",") if f.strip()]
            try:
                rows.append([float(f) for f in fields])
            except ValueError:
                if not rows and [f.lower() for f in fields] == ["x", "y"]:
                    continue  # header
                raise TrajectoryError("waypoints_file", f"{p}:{n}: not an 'x, y' line: "
                                                         f"{line!r}") from None
        arr = np.asarray(rows, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise TrajectoryError("waypoints_file", f"{p}: expected (x, y) pairs, got shape "
                                                 f"{arr.shape}")
    return arr


# --- spline path ---------------------------------------------------------------------------
def _spline_second_derivatives(t: FloatArray, y: FloatArray, periodic: bool) -> FloatArray:
    """Knot second derivatives M_i of the interpolating cubic spline (natural or periodic)."""
    n = len(t) - 1
    h = np.diff(t)
    if periodic:
        # unknowns M_0..M_{n-1}, M_n = M_0; cyclic tridiagonal system
        a = np.zeros((n, n))
        rhs = np.zeros(n)
        for i in range(n):
            hp = h[i - 1]  # h_{i-1} (cyclic)
            hn = h[i]
            a[i, (i - 1) % n] += hp
            a[i, i] += 2.0 * (hp + hn)
            a[i, (i + 1) % n] += hn
            rhs[i] = 6.0 * ((y[i + 1] - y[i]) / hn - (y[i] - y[i - 1 if i > 0 else n - 1]) / hp)
        m = np.linalg.solve(a, rhs)
        return np.concatenate([m, m[:1]])
    m = np.zeros(n + 1)
    if n >= 2:
        a = np.zeros((n - 1, n - 1))
        rhs = np.zeros(n - 1)
        for i in range(1, n):
            r = i - 1
            if r > 0:
                a[r, r - 1] = h[i - 1]
            a[r, r] = 2.0 * (h[i - 1] + h[i])
            if r < n - 2:
                a[r, r + 1] = h[i]
            rhs[r] = 6.0 * ((y[i + 1] - y[i]) / h[i] - (y[i] - y[i - 1]) / h[i - 1])
        m[1:n] = np.linalg.solve(a, rhs)
    return m


def spline_path(points: npt.ArrayLike, closed: bool) -> ParametricPath:
    """C² cubic spline through ``points`` (N, 2), chord-length parametrized."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if not np.all(np.isfinite(pts)):
        raise TrajectoryError("waypoints", "waypoints must be finite")
    if closed:
        if len(pts) >= 2 and np.allclose(pts[0], pts[-1]):
            pts = pts[:-1]
        if len(pts) < 3:
            raise TrajectoryError("waypoints", f"a closed path needs >= 3 points, got {len(pts)}")
        pts = np.vstack([pts, pts[:1]])
    elif len(pts) < 2:
        raise TrajectoryError("waypoints", f"needs >= 2 points, got {len(pts)}")
    chords = np.hypot(*np.diff(pts, axis=0).T)
    if np.any(chords < 1e-6):
        i = int(np.argmin(chords))
        raise TrajectoryError("waypoints", f"points {i} and {i + 1} coincide")
    knots = np.concatenate([[0.0], np.cumsum(chords)])
    mx = _spline_second_derivatives(knots, pts[:, 0], closed)
    my = _spline_second_derivatives(knots, pts[:, 1], closed)
    h = chords

    def coeffs(y: FloatArray, m: FloatArray) -> FloatArray:
        b = np.diff(y) / h - h * (2.0 * m[:-1] + m[1:]) / 6.0
        return np.column_stack([y[:-1], b, 0.5 * m[:-1], np.diff(m) / (6.0 * h)])

    cx, cy = coeffs(pts[:, 0], mx), coeffs(pts[:, 1], my)

    def locate(u: FloatArray) -> tuple[npt.NDArray[np.intp], FloatArray]:
        j = np.clip(np.searchsorted(knots, u, side="right") - 1, 0, len(h) - 1)
        return j, u - knots[j]

    def p(u: FloatArray) -> tuple[FloatArray, FloatArray]:
        j, tau = locate(u)
        return tuple(  # type: ignore[return-value]
            c[j, 0] + tau * (c[j, 1] + tau * (c[j, 2] + tau * c[j, 3])) for c in (cx, cy))

    def dp(u: FloatArray) -> tuple[FloatArray, FloatArray]:
        j, tau = locate(u)
        return tuple(  # type: ignore[return-value]
            c[j, 1] + tau * (2.0 * c[j, 2] + 3.0 * tau * c[j, 3]) for c in (cx, cy))

    def ddp(u: FloatArray) -> tuple[FloatArray, FloatArray]:
        j, tau = locate(u)
        return tuple(2.0 * c[j, 2] + 6.0 * tau * c[j, 3] for c in (cx, cy))  # type: ignore[return-value]

    cells = int(min(20000, max(2000, 40 * len(h), knots[-1] / 0.01)))
    return ParametricPath(p, dp, ddp, 0.0, float(knots[-1]), closed=closed, cells=cells)


# --- timing --------------------------------------------------------------------------------
class TabulatedProfile:
    """Speed profile from speeds ``v`` [m/s] at arc lengths ``s`` [m], constant acceleration per cell."""

    def __init__(self, s: FloatArray, v: FloatArray) -> None:
        self._s = np.asarray(s, dtype=float)
        self._v = np.asarray(v, dtype=float)
        ds = np.diff(self._s)
        vsum = self._v[:-1] + self._v[1:]
        if np.any(vsum <= 0.0):
            raise TrajectoryError("max_lateral_accel_m_s2", "speed profile stalls (zero speed "
                                                            "inside the path)")
        dt = 2.0 * ds / vsum
        self._a = (self._v[1:] ** 2 - self._v[:-1] ** 2) / (2.0 * ds)
        self._t = np.concatenate([[0.0], np.cumsum(dt)])
        self.length_m = float(self._s[-1])
        self.duration_s = float(self._t[-1])

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration_s)
        k = np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, len(self._a) - 1)
        tau = t - self._t[k]
        a = self._a[k]
        v = np.maximum(self._v[k] + a * tau, 0.0)
        s = np.minimum(self._s[k] + self._v[k] * tau + 0.5 * a * tau * tau, self.length_m)
        end = t >= self.duration_s
        v = np.where(end, 0.0, v)
        a = np.where(end, 0.0, a)
        return s, v, a


def time_parametrize(path: Any, length_m: float, max_speed_m_s: float, max_accel_m_s2: float,
                     max_lateral_accel_m_s2: float, step_m: float = 0.05,
                     lap_length_m: float | None = None,
                     start_speed_m_s: float = 0.0) -> TabulatedProfile:
    """Speed profile along ``length_m`` of ``path`` to rest (forward/backward passes).

    ``path.evaluate(s)`` gives the curvature; ``lap_length_m`` wraps ``s`` for multi-lap
    closed paths. It starts at ``start_speed_m_s`` (0, or not finite: from rest), capped by
    the speed and lateral-acceleration limits at the start and by the distance to stop in.
    """
    n = max(2, math.ceil(length_m / step_m)) + 1
    s = np.linspace(0.0, length_m, n)
    ds = s[1] - s[0]
    half = np.concatenate([s[:1], 0.5 * (s[:-1] + s[1:]), s[-1:]])

    def curvature(q: FloatArray) -> FloatArray:
        if lap_length_m is not None:
            q = np.where(q >= length_m, lap_length_m, np.mod(q, lap_length_m))
        return np.abs(path.evaluate(q)[3])

    k_node, k_half = curvature(s), curvature(half)
    k_max = np.maximum(k_node, np.maximum(k_half[:-1], k_half[1:]))
    v_lim = np.minimum(max_speed_m_s,
                       np.sqrt(max_lateral_accel_m_s2 / np.maximum(k_max, 1e-12)))
    v = v_lim.copy()
    v[0] = min(max(0.0, start_speed_m_s), v_lim[0]) if math.isfinite(start_speed_m_s) else 0.0
    v[-1] = 0.0
    two_a_ds = 2.0 * max_accel_m_s2 * ds
    for i in range(n - 1):
        v[i + 1] = min(v[i + 1], math.sqrt(v[i] * v[i] + two_a_ds))
    for i in range(n - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] * v[i + 1] + two_a_ds))
    return TabulatedProfile(s, v)
