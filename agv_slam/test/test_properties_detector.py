"""Property tests (hypothesis): any LaserScan message through the detector node's conversion.

Design notes: ``docs/design.md`` (agv_slam/test/test_properties_detector.py).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import LaserScan

from agv_msgs_py.conversions import ConversionError, float32_array, landmark_array_to_points
from agv_msgs_py.robot_description import RobotDescription
from agv_slam.detector_base import DetectorConfig, ScanError
from agv_slam.detector_node import landmarks_from_scan
from agv_slam.scan_landmarks import landmarks_in_scan

CAUSES = {"wrong_frame", "empty_scan", "bad_angles", "bad_increment", "beam_count_mismatch",
          "bad_ranges"}
_weird = st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-30, -1.0, 1e30])
_beam = st.one_of(st.floats(0.0, 30.0, width=32), st.floats(width=32, allow_nan=True), _weird)
_angle = st.one_of(st.floats(-4.0, 4.0), _weird)


def _rod_scan(n: int, inc: float, rods: list[tuple[float, float]]) -> np.ndarray:
    """Exact ranges of rods (radius 2.5 cm) seen from the origin, +inf elsewhere."""
    a = -0.5 * (n - 1) * inc + inc * np.arange(n)
    u = np.stack([np.cos(a), np.sin(a)], axis=1)
    best = np.full(n, np.inf)
    for cx, cy in rods:
        c = np.array([cx, cy])
        b = u @ c
        disc = b * b - (c @ c - 0.025**2)
        with np.errstate(invalid="ignore"):
            t = b - np.sqrt(disc)
        best = np.minimum(best, np.where((disc >= 0.0) & (t > 0), t, np.inf))
    return best


@st.composite
def scans(draw: st.DrawFn) -> LaserScan:
    n = draw(st.integers(0, 500))
    consistent = draw(st.booleans())
    inc = draw(st.one_of(st.floats(1e-4, 0.05), _weird)) if not consistent else \
        draw(st.floats(1e-3, 0.02))
    if draw(st.booleans()):
        rods = draw(st.lists(st.tuples(st.floats(0.3, 10.0), st.floats(-5.0, 5.0)),
                             max_size=6))
        r = _rod_scan(n, inc if math.isfinite(inc) and inc > 0 else 0.01, rods)
        # sprinkle invalid beams into the rod scene
        idx = draw(st.lists(st.integers(0, max(n - 1, 0)), max_size=20))
        vals = draw(st.lists(_weird, min_size=len(idx), max_size=len(idx)))
        if n:
            r[idx] = vals
    else:
        r = np.array(draw(st.lists(_beam, min_size=n, max_size=n)), dtype=np.float64)
    amin = -0.5 * (n - 1) * inc if consistent else draw(_angle)
    amax = amin + (n - 1) * inc if consistent else draw(_angle)
    msg = LaserScan()
    msg.header.frame_id = draw(st.sampled_from(["laser", "laser", "base_link", ""]))
    msg.header.stamp.sec = draw(st.integers(0, 2**31 - 1))
    msg.angle_min, msg.angle_max, msg.angle_increment = float(amin), float(amax), float(inc)
    msg.range_min = draw(st.one_of(st.floats(0.0, 1.0), _weird))
    msg.range_max = draw(st.one_of(st.floats(0.5, 50.0), _weird))
    with np.errstate(over="ignore"):
        msg.ranges = float32_array(r.astype(np.float32))
    return msg


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(msg=scans(), method=st.sampled_from(["cluster", "spike"]),
       frame=st.sampled_from(["laser", ""]))
def test_any_scan_message_gives_finite_landmarks_or_a_documented_error(
        msg: LaserScan, method: str, frame: str) -> None:
    cfg = DetectorConfig(method=method, robot=RobotDescription(laser_frame=frame))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning from NaN/inf arithmetic either
        try:
            out = landmarks_from_scan(msg, cfg)
        except ScanError as exc:
            assert exc.cause in CAUSES, exc.cause
            event(f"skipped: {exc.cause}")
            assert str(exc)  # says what was wrong
            return
        except ConversionError as exc:
            assert str(exc)
            return
        problems = landmarks_in_scan(msg, cfg).problems
    assert out.header == msg.header
    pts = landmark_array_to_points(out)
    event("used, with landmarks" if len(pts) else "used, no landmark")
    assert pts.ndim == 2 and pts.shape[1] == 2 and np.isfinite(pts).all()
    assert np.all(np.hypot(*pts.T) <= cfg.max_range_m + cfg.rod_diameter_m)
    assert all(isinstance(v, int) and v > 0 for v in problems.values())
    r = np.asarray(msg.ranges, dtype=np.float64)
    assert problems.get("nan_beams", 0) == int(np.isnan(r).sum())
