"""Property tests (hypothesis): random encoder streams and detections through EKF-SLAM.

Design notes: ``docs/design.md`` (agv_slam/test/test_properties_ekf.py).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from agv_slam.landmark_evidence import LandmarksConfig
from agv_slam.slam_pipeline import SlamPipeline
from tests.support.evaluation import slam_config

MS = 1_000_000
_weird = st.sampled_from([math.nan, math.inf, -math.inf])
_points = st.sampled_from([(2.0, 0.5), (3.0, -1.0), (1.0, 1.5), (4.0, 0.0), (0.5, -0.3)])

#: every look a full one, a candidate mapped at its second sighting (log 99 = 4.595)
SECOND_SIGHTING = LandmarksConfig(look_interval_s=0.0, confirm_log_odds=4.5)


@st.composite
def wheel_event(draw: st.DrawFn) -> tuple[str, int, float, float]:
    kind = draw(st.sampled_from(["step"] * 8 + ["dup", "back_small", "back_big", "gap",
                                                  "jump", "nonfinite"]))
    dt = {"step": draw(st.integers(5, 40)) * MS, "dup": 0, "back_small": -draw(
        st.integers(1, 500)) * MS, "back_big": -draw(st.integers(1100, 100_000)) * MS,
          "gap": draw(st.integers(1000, 600_000)) * MS, "jump": 20 * MS,
          "nonfinite": 20 * MS}[kind]
    slow = st.one_of(st.just(0.0), st.floats(-1.0, 1.0), st.floats(-12.0, 12.0))
    rate = draw(slow), draw(slow)
    if kind == "jump":
        rate = (draw(st.floats(-1e6, 1e6)), draw(st.floats(-1e6, 1e6)))
    return kind, dt, rate[0], rate[1]


@st.composite
def detection_event(draw: st.DrawFn) -> tuple[str, int, np.ndarray]:
    k = draw(st.integers(0, 4))
    base = [draw(_points) for _ in range(k)]
    pts = np.array(base, dtype=float).reshape(-1, 2)
    pts += np.array(draw(st.lists(st.floats(-0.02, 0.02), min_size=2 * k, max_size=2 * k))
                    ).reshape(-1, 2)
    if k and draw(st.integers(0, 5)) == 0:
        pts[draw(st.integers(0, k - 1))] = draw(st.sampled_from(
            [(math.nan, 1.0), (math.inf, 0.0), (0.0, 0.0), (1e-9, 0.0), (1e9, -1e9)]))
    return "det", draw(st.integers(-150, 50)) * MS, pts


def _assert_psd(P: np.ndarray) -> None:
    assert np.all(np.isfinite(P))
    assert np.array_equal(P, P.T) or np.allclose(P, P.T, rtol=0.0, atol=1e-12 * max(
        1.0, float(np.abs(P).max())))
    eig = np.linalg.eigvalsh(0.5 * (P + P.T))
    assert eig[0] >= -1e-9 * max(1.0, float(eig[-1])), eig


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(events=st.lists(st.one_of(wheel_event(), detection_event()),
                       min_size=30, max_size=150),
       joseph=st.booleans(), max_landmarks=st.sampled_from([2, 1000]))
def test_random_streams_keep_the_filter_finite_symmetric_and_psd(events, joseph, max_landmarks):
    cfg = slam_config(joseph_update=joseph, landmarks__max_count=max_landmarks,
                     landmarks__initial_capacity=1,
                     landmarks=SECOND_SIGHTING)
    pipe = SlamPipeline(cfg)
    t_ns, phi = 1_000 * MS, np.zeros(2)  # stamps [ns], (left, right) angles [rad]
    for ev in events:
        if ev[0] == "det":
            _, offset, pts = ev
            pipe.on_landmarks(max(0, t_ns + offset), pts)
        else:
            kind, dt, w_l, w_r = ev
            t_ns = max(0, t_ns + dt)
            if kind == "jump":
                phi = phi + (w_l, w_r)
            else:
                phi = phi + np.array([w_l, w_r]) * max(dt, 0) * 1e-9
            left, right = (math.nan, phi[1]) if kind == "nonfinite" else phi
            est = pipe.on_wheel_state(t_ns, float(left), float(right), w_l, w_r)
            if est is not None:
                assert np.all(np.isfinite(est.pose)) and est.stamp_ns == t_ns
                assert math.isfinite(est.linear_velocity) and math.isfinite(est.angular_velocity)
                _assert_psd(est.covariance)
        pipe.drain_warnings()
        ekf = pipe.ekf
        assert np.all(np.isfinite(ekf.x))
        _assert_psd(ekf.P)
        assert ekf.n_landmarks <= max_landmarks
        assert -math.pi <= ekf.x[2] < math.pi
    s = pipe.stats
    # Only a step back of more than time_jump_reset_s behind the newest accepted stamp
    # resets the filter (several small steps back can add up to one).
    newest, big_backs, t_sim = None, 0, 1_000 * MS
    for ev in events:
        if ev[0] == "det":
            continue
        t_sim = max(0, t_sim + ev[1])
        if ev[0] == "nonfinite":
            continue
        if newest is None or t_sim > newest:
            newest = t_sim
        elif newest - t_sim > cfg.timing.time_jump_reset_s * 1e9:
            newest, big_backs = t_sim, big_backs + 1
    assert s.resets == big_backs
    event(f"{min(pipe.ekf.n_landmarks, 3)}+ landmarks" if pipe.ekf.n_landmarks >= 3
          else f"{pipe.ekf.n_landmarks} landmarks")
    if s.resets:
        event("reset")
    if s.encoder_resyncs:
        event("encoder resync")
    if s.gap_substeps:
        event("gap in sub-steps")
