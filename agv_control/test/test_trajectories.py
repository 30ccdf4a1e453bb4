"""Trajectory library vs closed-form values, invariants and failure paths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agv_control.paths import TrajectoryError
from agv_control.trajectories import (
    KINDS,
    RaisedCosineProfile,
    ReferenceState,
    make_trajectory,
    trajectory_from_parameters,
)

V, A = 0.5, 0.25  # defaults: cruise speed [m/s], ramp peak acceleration [m/s²]
T_RAMP = math.pi * V / (2 * A)  # raised-cosine ramp duration = π s
D_RAMP = V * T_RAMP / 2  # distance covered by one ramp


def cruise_time(s: float) -> float:
    """Time at which arc length ``s`` is reached during cruise (default profile)."""
    assert s >= D_RAMP
    return T_RAMP + (s - D_RAMP) / V


def test_raised_cosine_profile_closed_form() -> None:
    prof = RaisedCosineProfile(10.0, V, A)
    assert prof.ramp_s == pytest.approx(math.pi)
    assert prof.duration_s == pytest.approx(2 * math.pi + (10.0 - 2 * D_RAMP) / V)
    s, v, a = prof.evaluate(np.array([0.0, T_RAMP / 2, T_RAMP, prof.duration_s, 1e9]))
    # ramp midpoint: v = V/2, s = V/2·(T/2 − T/π), a = peak = A
    assert v[1] == pytest.approx(V / 2)
    assert s[1] == pytest.approx(V / 2 * (T_RAMP / 2 - T_RAMP / math.pi))
    assert a[1] == pytest.approx(A)
    assert (s[2], v[2]) == pytest.approx((D_RAMP, V))
    assert (s[0], v[0], s[3], v[3], s[4], v[4]) == pytest.approx((0, 0, 10, 0, 10, 0))
    ts = np.linspace(0, prof.duration_s, 5001)
    _, v_all, a_all = prof.evaluate(ts)
    assert np.max(np.abs(a_all)) == pytest.approx(A, rel=1e-4)
    assert np.all(v_all >= 0) and np.max(v_all) == pytest.approx(V)


def test_short_path_lowers_peak_speed() -> None:
    prof = RaisedCosineProfile(0.5, V, A)  # 2·D_RAMP = 1.57 m > 0.5 m
    assert prof.peak_speed_m_s == pytest.approx(math.sqrt(2 * A * 0.5 / math.pi))
    assert prof.cruise_s == pytest.approx(0.0)
    assert prof.evaluate(np.array([prof.duration_s]))[0][0] == pytest.approx(0.5)


def test_line_closed_form() -> None:
    tr = make_trajectory("line", length_m=10.0)
    t = cruise_time(4.0)
    ref = tr.sample(t)
    assert isinstance(ref, ReferenceState)
    assert (ref.x, ref.y, ref.theta, ref.v, ref.w) == pytest.approx((4.0, 0.0, 0.0, V, 0.0))
    end = tr.sample(tr.duration_s + 5.0)
    assert (end.x, end.v, end.w) == pytest.approx((10.0, 0.0, 0.0))


def test_circle_closed_form() -> None:
    r = 2.0
    tr = make_trajectory("circle", radius_m=r)
    assert tr.length_m == pytest.approx(2 * math.pi * r)
    s = 5.0
    phi = s / r  # angle travelled from the start (0, −R)
    ref = tr.sample(cruise_time(s))
    assert ref.x == pytest.approx(r * math.sin(phi), abs=1e-12)
    assert ref.y == pytest.approx(-r * math.cos(phi), abs=1e-12)
    assert ref.theta == pytest.approx(math.atan2(math.sin(phi), math.cos(phi)), abs=1e-12)
    assert (ref.v, ref.w) == pytest.approx((V, V / r))


def test_circle_clockwise_origin_and_laps() -> None:
    tr = make_trajectory("circle", radius_m=3.0, clockwise=True, origin_x_m=1.0,
                         origin_y_m=2.0, origin_yaw_rad=math.pi / 2, laps=2)
    # mirrored start (0, +3) heading +x, rotated by +90° and shifted by (1, 2)
    start = tr.start_pose()
    assert start == pytest.approx([1.0 - 3.0, 2.0, math.pi / 2], abs=1e-12)
    assert tr.length_m == pytest.approx(2 * 2 * math.pi * 3.0)
    ref = tr.sample(cruise_time(2 * math.pi * 3.0))  # exactly one lap: back at the start
    assert (ref.x, ref.y) == pytest.approx((start[0], start[1]), abs=1e-9)
    assert ref.w == pytest.approx(-V / 3.0)  # clockwise


def test_rounded_rectangle_closed_form() -> None:
    length, width, rc = 12.0, 6.0, 1.5
    tr = make_trajectory("rounded_rectangle")
    perimeter = 2 * (length - 2 * rc) + 2 * (width - 2 * rc) + 2 * math.pi * rc
    assert tr.length_m == pytest.approx(perimeter)
    assert tr.start_pose() == pytest.approx([0.0, -3.0, 0.0])
    s1 = length / 2 - rc  # end of the first straight
    ref = tr.sample(cruise_time(s1))
    assert (ref.x, ref.y, ref.theta) == pytest.approx((s1, -width / 2, 0.0), abs=1e-9)
    assert tr.sample(cruise_time(s1 - 0.01)).w == 0.0  # straight before the joint
    # middle of the first corner: centre (L/2 − rc, −W/2 + rc), angle −45°, heading +45°
    ref = tr.sample(cruise_time(s1 + math.pi * rc / 4))
    cx, cy = length / 2 - rc, -width / 2 + rc
    assert ref.x == pytest.approx(cx + rc * math.cos(-math.pi / 4), abs=1e-9)
    assert ref.y == pytest.approx(cy + rc * math.sin(-math.pi / 4), abs=1e-9)
    assert (ref.theta, ref.v, ref.w) == pytest.approx((math.pi / 4, V, V / rc))
    # half way round: top middle, heading −x (θ = π)
    ref = tr.sample(cruise_time(perimeter / 2))
    assert (ref.x, ref.y) == pytest.approx((0.0, width / 2), abs=1e-9)
    assert abs(abs(ref.theta) - math.pi) < 1e-9
    # the loop stays in x ∈ [−6, 6], y ∈ [−3, 3]
    poses = tr.sample_path(0.02)
    assert poses[:, 0].min() == pytest.approx(-6.0, abs=1e-4)
    assert poses[:, 0].max() == pytest.approx(6.0, abs=1e-4)
    assert poses[:, 1].min() == pytest.approx(-3.0, abs=1e-9)
    assert poses[:, 1].max() == pytest.approx(3.0, abs=1e-4)


def test_figure_eight_closed_form() -> None:
    length, width = 8.0, 4.0
    a, b = length / 2, width / 2
    tr = make_trajectory("figure_eight", length_m=length, width_m=width)
    # arc length against a fine polyline of the closed-form curve
    u = np.linspace(0, 2 * math.pi, 400001)
    poly = np.sum(np.hypot(np.diff(a * np.sin(u)), np.diff(b * np.sin(2 * u))))
    assert tr.length_m == pytest.approx(poly, rel=1e-8)
    # every sample lies on the lemniscate (y/2b)² = (x/a)²·(1 − (x/a)²)
    ts = np.linspace(0, tr.duration_s, 3001)
    ref = tr.sample_many(ts)
    xa, yb = ref[:, 0] / a, ref[:, 1] / (2 * b)
    assert np.max(np.abs(yb**2 - xa**2 * (1 - xa**2))) < 1e-12
    # start at the crossing heading atan2(2b, a); a quarter of the length later the lobe
    # tip (a, 0) heading −π/2 with curvature κ = −a / (4b²)
    assert tr.start_pose() == pytest.approx([0.0, 0.0, math.atan2(2 * b, a)], abs=1e-12)
    tip = tr.sample(cruise_time(tr.length_m / 4))
    assert (tip.x, tip.y, tip.theta) == pytest.approx((a, 0.0, -math.pi / 2), abs=1e-9)
    assert (tip.v, tip.w) == pytest.approx((V, -a / (4 * b * b) * V), rel=1e-9)


@pytest.mark.parametrize("kind", KINDS)
def test_reference_obeys_unicycle_kinematics(kind: str) -> None:
    """ẋ_r = V_r cos θ_r, ẏ_r = V_r sin θ_r, θ̇_r = ω_r (central differences of the samples)."""
    params = {"waypoints": (0, 0, 3, 0, 5, 2, 8, 2)} if kind == "waypoints" else {}
    tr = make_trajectory(kind, **params)
    h = 1e-4
    ts = np.linspace(0.5, tr.duration_s - 0.5, 400)
    ref, plus, minus = tr.sample_many(ts), tr.sample_many(ts + h), tr.sample_many(ts - h)
    dx = (plus[:, 0] - minus[:, 0]) / (2 * h)
    dy = (plus[:, 1] - minus[:, 1]) / (2 * h)
    dth = np.arctan2(np.sin(plus[:, 2] - minus[:, 2]), np.cos(plus[:, 2] - minus[:, 2])) / (2 * h)
    assert np.max(np.abs(dx - ref[:, 3] * np.cos(ref[:, 2]))) < 1e-6
    assert np.max(np.abs(dy - ref[:, 3] * np.sin(ref[:, 2]))) < 1e-6
    if kind != "rounded_rectangle":  # its curvature jumps at the line/arc joints
        assert np.max(np.abs(dth - ref[:, 4])) < 1e-5
    assert np.all(ref[:, 3] >= 0.0)  # the library only drives forward
    assert tr.sample(0.0).v == 0.0 and tr.sample(tr.duration_s).v == 0.0


def test_trajectory_from_parameters_ignores_other_keys() -> None:
    params = {"trajectory": "circle", "radius_m": 2.0, "k1": 3.0, "corner_radius_m": 9.0,
              "pose_topic": "/x"}
    tr = trajectory_from_parameters(params)
    assert tr.kind == "circle" and tr.length_m == pytest.approx(4 * math.pi)
    assert trajectory_from_parameters({}).kind == "rounded_rectangle"


@pytest.mark.parametrize(("kind", "params", "match"), [
    ("spiral", {}, "unknown kind"),
    ("circle", {"radus_m": 2.0}, "radus_m"),
    ("line", {"laps": 2}, "laps"),
    ("circle", {"laps": 0}, "laps"),
    ("rounded_rectangle", {"corner_radius_m": 3.5}, "corner_radius_m"),
    ("circle", {"radius_m": -1.0}, "radius_m"),
    ("line", {"cruise_speed_m_s": math.nan}, "cruise_speed_m_s"),
])
def test_bad_parameters_are_named(kind: str, params: dict[str, object], match: str) -> None:
    with pytest.raises(TrajectoryError, match=match):
        make_trajectory(kind, **params)
