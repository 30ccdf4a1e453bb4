"""Waypoint trajectories: file formats, spline geometry, time parametrization limits."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from agv_control.paths import TrajectoryError
from agv_control.trajectories import make_trajectory
from agv_control.waypoints import load_waypoints, spline_path, waypoints_from_flat

PTS = [(0.0, 0.0), (3.0, 0.0), (5.0, 2.0), (5.0, 5.0), (2.0, 6.0)]


def flat(points: list[tuple[float, float]]) -> tuple[float, ...]:
    return tuple(c for p in points for c in p)


def test_flat_list_and_odd_count() -> None:
    assert waypoints_from_flat([1, 2, 3, 4]).tolist() == [[1, 2], [3, 4]]
    with pytest.raises(TrajectoryError, match="even number"):
        waypoints_from_flat([1, 2, 3])


def test_csv_and_yaml_files(tmp_path: Path) -> None:
    csv = tmp_path / "w.csv"
    csv.write_text("# hall loop\nx,y\n0, 0\n3.0,0  # corner\n\n5,2\n", encoding="utf-8")
    assert load_waypoints(csv).tolist() == [[0, 0], [3, 0], [5, 2]]
    yml = tmp_path / "w.yaml"
    yml.write_text("waypoints: [[0, 0], [3, 0], [5, 2]]\n", encoding="utf-8")
    assert load_waypoints(yml).tolist() == [[0, 0], [3, 0], [5, 2]]
    tr = make_trajectory("waypoints", waypoints_file=str(yml))
    assert tr.sample(tr.duration_s).pose[:2] == pytest.approx([5, 2], abs=1e-9)


def test_bad_files_are_reported(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("0,0\n1,one\n", encoding="utf-8")
    with pytest.raises(TrajectoryError, match=r"bad.csv:2"):
        load_waypoints(bad)
    with pytest.raises(TrajectoryError, match="cannot read"):
        load_waypoints(tmp_path / "missing.csv")
    with pytest.raises(TrajectoryError, match="coincide"):
        spline_path([(0, 0), (0, 0), (1, 1)], closed=False)
    with pytest.raises(TrajectoryError, match=">= 2 points"):
        make_trajectory("waypoints", waypoints=(1.0, 1.0))


def test_two_points_give_a_straight_line_with_trapezoid_timing() -> None:
    # L = 10 m, V = 0.5 m/s, a = 0.25 m/s²: accelerate over V²/2a = 0.5 m (2 s), cruise 9 m
    # (18 s), brake 2 s -> 22 s; straight: θ = atan2(3, 4), κ = 0.
    tr = make_trajectory("waypoints", waypoints=(0, 0, 8, 6), cruise_speed_m_s=0.5,
                         ramp_accel_m_s2=0.25)
    assert tr.length_m == pytest.approx(10.0, rel=1e-12)
    assert tr.duration_s == pytest.approx(22.0, rel=1e-9)
    ref = tr.sample(1.0)  # mid ramp: v = a·t, s = a·t²/2
    assert ref.v == pytest.approx(0.25)
    assert math.hypot(ref.x, ref.y) == pytest.approx(0.125)
    assert ref.theta == pytest.approx(math.atan2(6, 8)) and ref.w == pytest.approx(0.0, abs=1e-12)


def test_spline_interpolates_and_is_curvature_continuous() -> None:
    path = spline_path(PTS, closed=False)
    s = np.linspace(0, path.length_m, 200001)
    x, y, _, k = path.evaluate(s)
    for px, py in PTS:
        assert np.min(np.hypot(x - px, y - py)) < 1e-3
    # natural spline: zero curvature at both ends; C²: no curvature jump at the knots
    assert abs(k[0]) < 1e-9 and abs(k[-1]) < 1e-9
    ds = s[1] - s[0]
    assert np.max(np.abs(np.diff(k))) < 50 * ds  # |dκ/ds| bounded, no steps


def test_limits_are_respected() -> None:
    v_max, a_max, a_lat = 0.6, 0.3, 0.2
    tr = make_trajectory("waypoints", waypoints=flat(PTS), cruise_speed_m_s=v_max,
                         ramp_accel_m_s2=a_max, max_lateral_accel_m_s2=a_lat)
    ts = np.linspace(0, tr.duration_s, 20001)
    ref = tr.sample_many(ts)
    acc, kappa = tr.acceleration_many(ts)
    assert np.max(ref[:, 3]) <= v_max + 1e-12
    assert np.max(np.abs(acc)) <= a_max + 1e-9
    assert np.max(ref[:, 3] ** 2 * np.abs(kappa)) <= a_lat * 1.02
    assert np.max(ref[:, 3] ** 2 * np.abs(kappa)) > 0.9 * a_lat  # the limit is active
    assert ref[0, 3] == 0.0 and ref[-1, 3] == 0.0
    assert ref[-1, :2] == pytest.approx(PTS[-1], abs=1e-9)
    assert ref[0, :2] == pytest.approx(PTS[0], abs=1e-12)


def test_closed_waypoint_loop_with_laps() -> None:
    square = (0, 0, 4, 0, 4, 4, 0, 4)
    one = make_trajectory("waypoints", waypoints=square, waypoints_closed=True)
    two = make_trajectory("waypoints", waypoints=square, waypoints_closed=True, laps=2)
    assert two.length_m == pytest.approx(2 * one.length_m)
    end = two.sample(two.duration_s)
    assert end.pose == pytest.approx(two.start_pose(), abs=1e-9)
    # heading and curvature continuous across the closure (periodic spline)
    _x, _y, th, k = one.path.evaluate(np.array([0.0, one.path.length_m]))
    assert math.cos(th[0] - th[1]) == pytest.approx(1.0, abs=1e-12)
    assert k[0] == pytest.approx(k[1], abs=1e-9)
    with pytest.raises(TrajectoryError, match="laps"):
        make_trajectory("waypoints", waypoints=square, laps=2)
