"""Arc-length parametrized geometric paths: pure numpy, no rclpy.

The building blocks of :mod:`agv_control.trajectories` and :mod:`agv_control.waypoints`:
chains of constant-curvature segments (lines, arcs) and regular curves given in closed
form, each evaluated as (x, y, θ, κ) at arc lengths ``s``.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from agv_control.errors import AgvControlError
from agv_msgs_py.config import ConfigError

FloatArray = npt.NDArray[np.float64]


class TrajectoryError(AgvControlError, ConfigError):
    """A trajectory cannot be built from its parameters (names the parameter)."""



# --- geometric paths (arc-length parametrized) -------------------------------------------
class Path(Protocol):
    length_m: float
    closed: bool

    def evaluate(self, s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(x, y, θ, κ) at arc lengths ``s`` ∈ [0, length_m] (θ unwrapped, κ [1/m])."""
        ...


@dataclass(frozen=True)
class Segment:
    """Constant-curvature piece: start pose (x0, y0, θ0), ``length_m``, ``curvature`` [1/m]."""

    x0: float
    y0: float
    theta0: float
    length_m: float
    curvature: float

    def end(self) -> tuple[float, float, float]:
        x, y, th, _ = self.evaluate(np.array([self.length_m]))
        return float(x[0]), float(y[0]), float(th[0])

    def evaluate(self, s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        k = self.curvature
        th = self.theta0 + k * s
        if abs(k) < 1e-12:
            x = self.x0 + s * math.cos(self.theta0)
            y = self.y0 + s * math.sin(self.theta0)
        else:
            x = self.x0 + (np.sin(th) - math.sin(self.theta0)) / k
            y = self.y0 - (np.cos(th) - math.cos(self.theta0)) / k
        return x, y, th, np.full_like(s, k)

    def at(self, s: float) -> tuple[float, float, float, float]:
        """:meth:`evaluate` at one arc length ``s`` [m] (scalar math, no arrays)."""
        k = self.curvature
        th = self.theta0 + k * s
        if abs(k) < 1e-12:
            return (self.x0 + s * math.cos(self.theta0), self.y0 + s * math.sin(self.theta0),
                    th, k)
        return (self.x0 + (math.sin(th) - math.sin(self.theta0)) / k,
                self.y0 - (math.cos(th) - math.cos(self.theta0)) / k, th, k)


class SegmentPath:
    """A chain of constant-curvature segments (lines and arcs), G¹ by construction."""

    def __init__(self, segments: Sequence[Segment], closed: bool) -> None:
        self.segments = list(segments)
        self.closed = closed
        lengths = np.array([seg.length_m for seg in self.segments])
        self._starts = np.concatenate([[0.0], np.cumsum(lengths)])
        self._start_list = [float(v) for v in self._starts]
        self.length_m = float(self._starts[-1])

    @staticmethod
    def chain(x0: float, y0: float, theta0: float, pieces: Sequence[tuple[float, float]],
              closed: bool) -> SegmentPath:
        """Build from (length, curvature) pieces starting at (x0, y0, θ0)."""
        segs: list[Segment] = []
        x, y, th = x0, y0, theta0
        for length, k in pieces:
            if length <= 0.0:
                continue
            seg = Segment(x, y, th, length, k)
            segs.append(seg)
            x, y, th = seg.end()
        return SegmentPath(segs, closed)

    def evaluate(self, s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length_m)
        idx = np.clip(np.searchsorted(self._starts, s, side="right") - 1, 0, len(self.segments) - 1)
        out = [np.empty_like(s) for _ in range(4)]
        for i in np.unique(idx):
            m = idx == i
            vals = self.segments[i].evaluate(s[m] - self._starts[i])
            for o, val in zip(out, vals, strict=True):
                o[m] = val
        return out[0], out[1], out[2], out[3]

    def at(self, s: float) -> tuple[float, float, float, float]:
        """:meth:`evaluate` at one arc length ``s`` [m]: the tracker's per-command sample."""
        s = min(max(float(s), 0.0), self.length_m)
        i = min(max(bisect.bisect_right(self._start_list, s) - 1, 0), len(self.segments) - 1)
        return self.segments[i].at(s - self._start_list[i])


CurveFn = Callable[[FloatArray], tuple[FloatArray, FloatArray]]

_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(8)


class ParametricPath:
    """Arc-length view of a regular curve p(u), u ∈ [u0, u1], given p, p′, p″ in closed form.

    Arc length S(u) = ∫|p′| is tabulated with 8-point Gauss–Legendre per cell; s → u is
    inverted with Newton steps on the exact integrand, so positions, heading
    θ = atan2(y′, x′) and curvature κ = (x′y″ − y′x″)/|p′|³ are exact to round-off.
    """

    def __init__(self, p: CurveFn, dp: CurveFn, ddp: CurveFn, u0: float, u1: float,
                 closed: bool, cells: int = 4000) -> None:
        self._p, self._dp, self._ddp = p, dp, ddp
        self.closed = closed
        self._u = np.linspace(u0, u1, cells + 1)
        seg = self._gauss(self._u[:-1], self._u[1:])
        self._s = np.concatenate([[0.0], np.cumsum(seg)])
        self.length_m = float(self._s[-1])
        if not self.length_m > 0.0:
            raise TrajectoryError("waypoints", "path has zero length")

    def _speed(self, u: FloatArray) -> FloatArray:
        dx, dy = self._dp(u)
        return np.hypot(dx, dy)

    def _gauss(self, a: FloatArray, b: FloatArray) -> FloatArray:
        half = 0.5 * (b - a)
        mid = 0.5 * (b + a)
        nodes = mid[..., None] + half[..., None] * _GAUSS_X
        return (self._speed(nodes) @ _GAUSS_W) * half

    def u_of_s(self, s: FloatArray) -> FloatArray:
        """Curve parameter at arc length ``s`` (Newton on S(u) − s = 0)."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length_m)
        u = np.interp(s, self._s, self._u)
        for _ in range(6):
            j = np.clip(np.searchsorted(self._u, u, side="right") - 1, 0, len(self._u) - 2)
            s_u = self._s[j] + self._gauss(self._u[j], u)
            step = (s_u - s) / np.maximum(self._speed(u), 1e-12)
            u = np.clip(u - step, self._u[0], self._u[-1])
            if float(np.max(np.abs(step), initial=0.0)) < 1e-13 * (1.0 + abs(self._u[-1])):
                break
        return u

    def evaluate(self, s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        u = self.u_of_s(s)
        x, y = self._p(u)
        dx, dy = self._dp(u)
        ddx, ddy = self._ddp(u)
        sp = np.hypot(dx, dy)
        kappa = (dx * ddy - dy * ddx) / np.maximum(sp, 1e-12) ** 3
        return x, y, np.arctan2(dy, dx), kappa
