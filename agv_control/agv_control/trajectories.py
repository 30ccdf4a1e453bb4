"""Reference trajectories for the tracker: pure numpy, no rclpy.

Design notes: ``docs/design.md`` (trajectories.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from agv_control.paths import ParametricPath, Path, SegmentPath, TrajectoryError
from agv_control.waypoints import load_waypoints, spline_path, time_parametrize, waypoints_from_flat
from agv_msgs_py.geometry import wrap_angle, wrap_angles

FloatArray = npt.NDArray[np.float64]

KINDS = ("line", "circle", "figure_eight", "rounded_rectangle", "waypoints")


@dataclass(frozen=True)
class ReferenceState:
    """Reference of paper Sec. 2.2 at time ``t``: (x_r, y_r, θ_r) [m, m, rad], V_r [m/s], ω_r [rad/s]."""

    x: float
    y: float
    theta: float
    v: float
    w: float
    t: float = 0.0

    @property
    def pose(self) -> FloatArray:
        """(x_r, y_r, θ_r) as an array."""
        return np.array([self.x, self.y, self.theta])


class Trajectory(Protocol):
    """What the tracker and the tools need from a trajectory."""

    duration_s: float

    def sample(self, t: float) -> ReferenceState:
        """Reference at trajectory time ``t`` [s] (clamped to [0, duration_s])."""
        ...

    def sample_many(self, ts: npt.ArrayLike) -> FloatArray:
        """(N, 5) array of (x, y, θ, V, ω) at the times ``ts`` [s]."""
        ...


# --- speed profiles ----------------------------------------------------------------------
class SpeedProfile(Protocol):
    length_m: float
    duration_s: float

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(s [m], ds/dt [m/s], d²s/dt² [m/s²]) at times ``t`` (clamped to the profile)."""
        ...


class RaisedCosineProfile:
    """Rest → cruise → rest along ``length_m`` with raised-cosine ramps.

    Ramp: ``V(t) = V_c/2·(1 − cos(πt/T))`` with ``T = π·V_c / (2·a_max)`` so that the peak
    acceleration is ``a_max``; each ramp covers ``V_c·T/2``. When the path is too short
    to reach ``V_c`` the peak speed is lowered to ``sqrt(2·a_max·L/π)``.
    """

    def __init__(self, length_m: float, cruise_speed_m_s: float, max_accel_m_s2: float) -> None:
        if not (length_m > 0.0 and math.isfinite(length_m)):
            raise TrajectoryError("length_m", f"path length must be > 0, got {length_m}")
        if not (cruise_speed_m_s > 0.0 and math.isfinite(cruise_speed_m_s)):
            raise TrajectoryError("cruise_speed_m_s", f"must be > 0, got {cruise_speed_m_s}")
        if not (max_accel_m_s2 > 0.0 and math.isfinite(max_accel_m_s2)):
            raise TrajectoryError("ramp_accel_m_s2", f"must be > 0, got {max_accel_m_s2}")
        self.length_m = float(length_m)
        v = float(cruise_speed_m_s)
        ramp_dist = math.pi * v * v / (4.0 * max_accel_m_s2)
        if 2.0 * ramp_dist > self.length_m:
            v = math.sqrt(2.0 * max_accel_m_s2 * self.length_m / math.pi)
            ramp_dist = 0.5 * self.length_m
        self.peak_speed_m_s = v
        self.ramp_s = math.pi * v / (2.0 * max_accel_m_s2)
        self.ramp_dist_m = ramp_dist
        self.cruise_s = (self.length_m - 2.0 * ramp_dist) / v
        self.duration_s = 2.0 * self.ramp_s + self.cruise_s

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration_s)
        v_c, tr, d_r = self.peak_speed_m_s, self.ramp_s, self.ramp_dist_m
        k = math.pi / tr
        s = np.empty_like(t)
        v = np.empty_like(t)
        a = np.empty_like(t)
        up = t < tr
        down = t > tr + self.cruise_s
        mid = ~(up | down)
        tu = t[up]
        s[up] = 0.5 * v_c * (tu - np.sin(k * tu) / k)
        v[up] = 0.5 * v_c * (1.0 - np.cos(k * tu))
        a[up] = 0.5 * v_c * k * np.sin(k * tu)
        s[mid] = d_r + v_c * (t[mid] - tr)
        v[mid] = v_c
        a[mid] = 0.0
        td = t[down] - (tr + self.cruise_s)
        s[down] = d_r + v_c * self.cruise_s + v_c * td - 0.5 * v_c * (td - np.sin(k * td) / k)
        v[down] = 0.5 * v_c * (1.0 + np.cos(k * td))
        a[down] = -0.5 * v_c * k * np.sin(k * td)
        end = t >= self.duration_s
        s[end] = self.length_m
        v[end] = 0.0
        a[end] = 0.0
        return s, v, a

    def at(self, t: float) -> tuple[float, float, float]:
        """:meth:`evaluate` at one time ``t`` [s] (scalar math, no arrays)."""
        t = min(max(float(t), 0.0), self.duration_s)
        if t >= self.duration_s:
            return self.length_m, 0.0, 0.0
        v_c, tr, d_r = self.peak_speed_m_s, self.ramp_s, self.ramp_dist_m
        k = math.pi / tr
        if t < tr:
            return (0.5 * v_c * (t - math.sin(k * t) / k), 0.5 * v_c * (1.0 - math.cos(k * t)),
                    0.5 * v_c * k * math.sin(k * t))
        if t > tr + self.cruise_s:
            td = t - (tr + self.cruise_s)
            return (d_r + v_c * self.cruise_s + v_c * td - 0.5 * v_c * (td - math.sin(k * td) / k),
                    0.5 * v_c * (1.0 + math.cos(k * td)), -0.5 * v_c * k * math.sin(k * td))
        return d_r + v_c * (t - tr), v_c, 0.0


# --- the trajectory -------------------------------------------------------------------------
class PathTrajectory:
    """Path × speed profile, placed in the map frame by ``origin`` (x, y, yaw).

    ``laps`` > 1 repeats a closed path (``s`` modulo the path length).
    """

    def __init__(self, kind: str, path: Path, profile: SpeedProfile, laps: int = 1,
                 origin: Sequence[float] = (0.0, 0.0, 0.0), mirror: bool = False) -> None:
        self.kind = kind
        self.path = path
        self.profile = profile
        self.laps = int(laps)
        self.origin = np.asarray(origin, dtype=float)
        self.mirror = mirror
        self.duration_s = float(profile.duration_s)
        self.length_m = float(profile.length_m)

    def _geometry(self, s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        if self.laps > 1:
            lap_len = self.path.length_m
            s_lap = np.where(s >= self.length_m, lap_len, np.mod(s, lap_len))
        else:
            s_lap = s
        x, y, th, k = self.path.evaluate(s_lap)
        if self.mirror:
            y, th, k = -y, -th, -k
        ox, oy, oth = self.origin
        c, sn = math.cos(oth), math.sin(oth)
        return ox + c * x - sn * y, oy + sn * x + c * y, wrap_angles(th + oth), k

    def sample_many(self, ts: npt.ArrayLike) -> FloatArray:
        t = np.atleast_1d(np.asarray(ts, dtype=float))
        s, v, _ = self.profile.evaluate(t)
        x, y, th, k = self._geometry(s)
        return np.column_stack([x, y, th, v, k * v])

    def sample(self, t: float) -> ReferenceState:
        profile_at = getattr(self.profile, "at", None)
        path_at = getattr(self.path, "at", None)
        if profile_at is None or path_at is None:
            row = self.sample_many([t])[0]
            return ReferenceState(float(row[0]), float(row[1]), float(row[2]), float(row[3]),
                                  float(row[4]), float(t))
        # Scalar path (segment chains with the raised-cosine profile): the same formulas as
        # sample_many without its array overhead; called twice per tracker command.
        s, v, _ = profile_at(t)
        if self.laps > 1:
            lap_len = self.path.length_m
            s = lap_len if s >= self.length_m else math.fmod(s, lap_len)
        x, y, th, k = path_at(s)
        if self.mirror:
            y, th, k = -y, -th, -k
        ox, oy, oth = (float(c) for c in self.origin)
        c, sn = math.cos(oth), math.sin(oth)
        return ReferenceState(ox + c * x - sn * y, oy + sn * x + c * y, wrap_angle(th + oth), v,
                              k * v, float(t))

    def acceleration_many(self, ts: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(dV_r/dt [m/s²], κ [1/m]) at the times ``ts``."""
        t = np.atleast_1d(np.asarray(ts, dtype=float))
        s, _, a = self.profile.evaluate(t)
        _, _, _, k = self._geometry(s)
        return a, k

    def sample_path(self, step_m: float = 0.05) -> FloatArray:
        """(N, 3) poses (x, y, θ) along one pass of the path, every ``step_m`` [m]."""
        total = self.path.length_m if self.laps > 1 else self.length_m
        n = max(2, math.ceil(total / max(step_m, 1e-3)) + 1)
        x, y, th, _ = self._geometry(np.linspace(0.0, total, n))
        return np.column_stack([x, y, th])

    def start_pose(self) -> FloatArray:
        """(x, y, θ) at t = 0 (where the AGV should be placed)."""
        return self.sample(0.0).pose


# --- shapes ------------------------------------------------------------------------------------
def _positive(name: str, value: float) -> float:
    v = float(value)
    if not (v > 0.0 and math.isfinite(v)):
        raise TrajectoryError(name, f"must be a finite number > 0, got {value}")
    return v


def line_path(length_m: float) -> SegmentPath:
    """Straight line from the origin along +x."""
    return SegmentPath.chain(0.0, 0.0, 0.0, [(_positive("length_m", length_m), 0.0)], closed=False)


def circle_path(radius_m: float) -> SegmentPath:
    """Counter-clockwise circle about the origin starting at (0, −R) heading +x."""
    r = _positive("radius_m", radius_m)
    return SegmentPath.chain(0.0, -r, 0.0, [(2.0 * math.pi * r, 1.0 / r)], closed=True)


def rounded_rectangle_path(length_m: float, width_m: float, corner_radius_m: float) -> SegmentPath:
    """Counter-clockwise rounded rectangle centred at the origin, starting at (0, −W/2) heading +x."""
    length = _positive("length_m", length_m)
    width = _positive("width_m", width_m)
    rc = _positive("corner_radius_m", corner_radius_m)
    if 2.0 * rc > min(length, width) + 1e-12:
        raise TrajectoryError("corner_radius_m",
                              f"{rc} m does not fit a {length} x {width} m rectangle "
                              f"(at most {0.5 * min(length, width)} m)")
    arc = (0.5 * math.pi * rc, 1.0 / rc)
    sx, sy = length - 2.0 * rc, width - 2.0 * rc
    pieces = [(0.5 * sx, 0.0), arc, (sy, 0.0), arc, (sx, 0.0), arc, (sy, 0.0), arc, (0.5 * sx, 0.0)]
    return SegmentPath.chain(0.0, -0.5 * width, 0.0, pieces, closed=True)


def figure_eight_path(length_m: float, width_m: float) -> ParametricPath:
    """Lemniscate (1:2 Lissajous) x = L/2·sin u, y = W/2·sin 2u, one loop u ∈ [0, 2π]."""
    a = 0.5 * _positive("length_m", length_m)
    b = 0.5 * _positive("width_m", width_m)

    def p(u: FloatArray) -> tuple[FloatArray, FloatArray]:
        return a * np.sin(u), b * np.sin(2.0 * u)

    def dp(u: FloatArray) -> tuple[FloatArray, FloatArray]:
        return a * np.cos(u), 2.0 * b * np.cos(2.0 * u)

    def ddp(u: FloatArray) -> tuple[FloatArray, FloatArray]:
        return -a * np.sin(u), -4.0 * b * np.sin(2.0 * u)

    return ParametricPath(p, dp, ddp, 0.0, 2.0 * math.pi, closed=True)


def waypoint_trajectory(p: Mapping[str, Any], origin: tuple[float, float, float],
                        laps: int) -> PathTrajectory:
    """The ``waypoints`` kind of :func:`make_trajectory`."""
    file = str(p["waypoints_file"] or "")
    pts = load_waypoints(file) if file else waypoints_from_flat(p["waypoints"])
    closed = bool(p["waypoints_closed"])
    path = spline_path(pts, closed)
    if laps > 1 and not closed:
        raise TrajectoryError("laps", f"open waypoint paths need laps = 1, got {laps}")
    a_lat = float(p["max_lateral_accel_m_s2"])
    step = float(p["path_step_m"])
    for name, val in (("max_lateral_accel_m_s2", a_lat), ("path_step_m", step)):
        if not (val > 0.0 and math.isfinite(val)):
            raise TrajectoryError(name, f"must be a finite number > 0, got {val}")
    total = laps * path.length_m
    profile = time_parametrize(path, total, float(p["cruise_speed_m_s"]),
                               float(p["ramp_accel_m_s2"]), a_lat, step,
                               lap_length_m=path.length_m if laps > 1 else None)
    return PathTrajectory("waypoints", path, profile, laps, origin, mirror=bool(p["clockwise"]))


#: One default per trajectory parameter, for every kind (TrackerConfig's defaults too).
DEFAULT_KIND = "rounded_rectangle"
TRAJECTORY_DEFAULTS: dict[str, Any] = {
    "cruise_speed_m_s": 0.5,
    "ramp_accel_m_s2": 0.25,
    "laps": 1,
    "clockwise": False,
    "origin_x_m": 0.0,
    "origin_y_m": 0.0,
    "origin_yaw_rad": 0.0,
    "length_m": 12.0,
    "width_m": 6.0,
    "corner_radius_m": 1.5,
    "radius_m": 3.0,
    "waypoints": (),
    "waypoints_file": "",
    "waypoints_closed": False,
    "max_lateral_accel_m_s2": 0.3,
    "path_step_m": 0.05,
}
_COMMON = ("cruise_speed_m_s", "ramp_accel_m_s2", "laps", "clockwise", "origin_x_m",
           "origin_y_m", "origin_yaw_rad")
_SHAPE_PARAMS: dict[str, tuple[str, ...]] = {
    "line": ("length_m",),
    "circle": ("radius_m",),
    "figure_eight": ("length_m", "width_m"),
    "rounded_rectangle": ("length_m", "width_m", "corner_radius_m"),
    "waypoints": ("waypoints", "waypoints_file", "waypoints_closed", "max_lateral_accel_m_s2",
                  "path_step_m"),
}


def trajectory_parameter_names(kind: str) -> tuple[str, ...]:
    """Names of the keyword parameters ``make_trajectory(kind, ...)`` accepts."""
    if kind not in _SHAPE_PARAMS:
        raise TrajectoryError("trajectory", f"unknown kind {kind!r}, expected one of {list(KINDS)}")
    return _COMMON + _SHAPE_PARAMS[kind]


def make_trajectory(kind: str, **params: Any) -> PathTrajectory:
    """Build a trajectory of ``kind`` (see docs/design.md for the parameters).

    Raises :class:`TrajectoryError` naming the parameter on unknown kinds/keywords or
    impossible values (e.g. a corner radius that does not fit).
    """
    names = trajectory_parameter_names(kind)
    unknown = sorted(set(params) - set(names))
    if unknown:
        raise TrajectoryError(unknown[0], f"not a parameter of a {kind!r} trajectory")
    p: dict[str, Any] = {**{n: TRAJECTORY_DEFAULTS[n] for n in names}, **params}
    laps = p["laps"]
    if isinstance(laps, bool) or not isinstance(laps, (int, np.integer)) or laps < 1:
        raise TrajectoryError("laps", f"must be an integer >= 1, got {laps!r}")
    origin = (float(p["origin_x_m"]), float(p["origin_y_m"]), float(p["origin_yaw_rad"]))
    if not all(math.isfinite(o) for o in origin):
        raise TrajectoryError("origin_x_m", f"origin must be finite, got {origin}")
    v_c = _positive("cruise_speed_m_s", p["cruise_speed_m_s"])
    acc = _positive("ramp_accel_m_s2", p["ramp_accel_m_s2"])
    path: Path
    if kind == "waypoints":
        return waypoint_trajectory(p, origin, int(laps))
    if kind == "line":
        path = line_path(p["length_m"])
    elif kind == "circle":
        path = circle_path(p["radius_m"])
    elif kind == "figure_eight":
        path = figure_eight_path(p["length_m"], p["width_m"])
    else:
        path = rounded_rectangle_path(p["length_m"], p["width_m"], p["corner_radius_m"])
    if laps > 1 and not path.closed:
        raise TrajectoryError("laps", f"a {kind!r} path is open: laps must be 1, got {laps}")
    profile = RaisedCosineProfile(laps * path.length_m, v_c, acc)
    return PathTrajectory(kind, path, profile, int(laps), origin, mirror=bool(p["clockwise"]))


def trajectory_from_parameters(params: Mapping[str, Any]) -> PathTrajectory:
    """The tracker's trajectory from its flat ROS parameters (a ``ros__parameters`` mapping).

    Keys of other kinds and non-trajectory parameters are ignored, so the supervisor can
    pass the tracker's YAML section as is (e.g. to get ``duration_s``).
    """
    kind = str(params.get("trajectory", DEFAULT_KIND))
    names = trajectory_parameter_names(kind)
    return make_trajectory(kind, **{k: params[k] for k in names if k in params})
