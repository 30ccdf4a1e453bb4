"""SlamPipeline: the timing policy shared by ekf_slam and slam_offline."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agv_slam.ekf import EkfSlam
from agv_slam.slam_config import SlamConfig
from agv_slam.slam_pipeline import SlamPipeline

MS = 1_000_000  # ns
ROD_LASER = np.array([[3.0, 0.5], [4.0, -1.0]])  # detections in the laser frame


def _cfg(**kw: object) -> SlamConfig:
    base: dict[str, object] = {"min_sightings": 1}
    base.update(kw)
    return SlamConfig(**base)  # type: ignore[arg-type]


def _wheels(n: int, dt_ms: int = 20, rate: tuple[float, float] = (5.0, 4.0)
            ) -> list[tuple[int, float, float]]:
    """(stamp_ns, left, right) at constant wheel rates [rad/s] from t = 1 s."""
    return [(1000 * MS + k * dt_ms * MS, rate[1] * k * dt_ms * 1e-3, rate[0] * k * dt_ms * 1e-3)
            for k in range(n)]


def test_detection_between_joint_states_is_applied_at_its_own_stamp() -> None:
    cfg = _cfg(detection_latency_s=0.0)
    pipe = SlamPipeline(cfg)
    ws = _wheels(3)
    pipe.on_wheel_state(ws[0][0], ws[0][1], ws[0][2])
    pipe.on_wheel_state(ws[1][0], ws[1][1], ws[1][2])
    t_det = ws[1][0] + 5 * MS  # a quarter into the next interval
    assert pipe.on_landmarks(t_det, ROD_LASER)
    assert pipe.ekf.n_landmarks == 0  # buffered until the joint state after it
    est = pipe.on_wheel_state(ws[2][0], ws[2][1], ws[2][2])
    assert est is not None and pipe.ekf.n_landmarks == 2
    # Reference: the same EKF driven by hand with interpolated wheel angles.
    ref = EkfSlam(cfg)
    ref.predict(ws[1][2] - ws[0][2], ws[1][1] - ws[0][1])
    f = 0.25
    d_r, d_l = ws[2][2] - ws[1][2], ws[2][1] - ws[1][1]
    ref.predict(f * d_r, f * d_l)
    ref.observe(np.column_stack([np.hypot(*ROD_LASER.T), np.arctan2(ROD_LASER[:, 1],
                                                                   ROD_LASER[:, 0])]),
                t_det * 1e-9)
    ref.predict((1 - f) * d_r, (1 - f) * d_l)
    assert np.allclose(est.pose, ref.pose(), atol=1e-15)
    assert np.allclose(pipe.ekf.P, ref.P, atol=1e-15)
    assert est.stamp_ns == ws[2][0]


def _run(events: list[tuple[str, int, object]], cfg: SlamConfig) -> tuple[list, SlamPipeline]:
    pipe = SlamPipeline(cfg)
    out = []
    for kind, t, payload in events:
        if kind == "w":
            left, right = payload  # type: ignore[misc]
            out.append(pipe.on_wheel_state(t, left, right))
        else:
            pipe.on_landmarks(t, payload)  # type: ignore[arg-type]
    return out, pipe


def test_estimates_depend_on_stamps_not_on_arrival_order_within_the_latency() -> None:
    cfg = _cfg(detection_latency_s=0.1)
    ws = _wheels(40)
    dets = [(ws[k][0] + 7 * MS, ROD_LASER + 0.001 * k) for k in range(2, 35, 3)]
    on_time: list[tuple[str, int, object]] = []
    delayed: list[tuple[str, int, object]] = []
    for k, (t, left, right) in enumerate(ws):
        on_time.append(("w", t, (left, right)))
        delayed.append(("w", t, (left, right)))
        for td, pts in dets:
            if ws[k][0] < td <= ws[k][0] + 20 * MS:
                on_time.insert(len(on_time) - 1, ("d", td, pts))  # before its joint state
            if ws[k][0] - 80 * MS < td <= ws[k][0] - 60 * MS:
                delayed.append(("d", td, pts))  # ~70 ms late, inside the latency
    a, pa = _run(on_time, cfg)
    b, pb = _run(delayed, cfg)
    assert pa.stats.detections_applied == pb.stats.detections_applied == len(dets)
    assert pb.stats.late_detections == 0
    for ea, eb in zip(a, b, strict=True):
        assert np.array_equal(ea.pose, eb.pose) and np.array_equal(ea.covariance, eb.covariance)
    assert np.array_equal(pa.ekf.P, pb.ekf.P)


def test_published_estimate_is_the_committed_filter_propagated() -> None:
    """With latency, the estimate at t equals a zero-latency filter (no detections)."""
    ws = _wheels(30, rate=(6.0, 3.0))
    lag, _ = _run([("w", t, (l_, r)) for t, l_, r in ws], _cfg(detection_latency_s=0.1))
    now, _ = _run([("w", t, (l_, r)) for t, l_, r in ws], _cfg(detection_latency_s=0.0))
    for a, b in zip(lag, now, strict=True):
        assert np.allclose(a.pose, b.pose, atol=1e-14)
        assert np.allclose(a.covariance, b.covariance, atol=1e-15)


def test_late_and_duplicate_messages_follow_the_policy() -> None:
    pipe = SlamPipeline(_cfg(detection_latency_s=0.0))
    ws = _wheels(4)
    for t, left, right in ws[:3]:
        pipe.on_wheel_state(t, left, right)
    assert pipe.on_wheel_state(ws[2][0], ws[2][1], ws[2][2]) is None  # duplicate stamp
    assert pipe.stats.duplicate_stamps == 1
    assert not pipe.on_landmarks(ws[1][0], ROD_LASER)  # older than the committed filter
    assert pipe.stats.late_detections == 1
    assert pipe.on_landmarks(ws[3][0] - 5 * MS, ROD_LASER)
    assert not pipe.on_landmarks(ws[3][0] - 5 * MS, ROD_LASER)  # duplicate stamp
    assert pipe.stats.duplicate_stamps == 2
    # A joint state slightly older than the newest: dropped as late, not a reset.
    assert pipe.on_wheel_state(ws[2][0] - 10 * MS, 0.0, 0.0) is None
    assert pipe.stats.late_wheel_states == 1 and pipe.stats.resets == 0
    causes = {c for c, _ in pipe.drain_warnings()}
    assert {"late_detection", "late_joint_state"} <= causes
    assert pipe.drain_warnings() == []


def test_detection_at_the_committed_stamp_is_applied_immediately() -> None:
    pipe = SlamPipeline(_cfg(detection_latency_s=0.0))
    ws = _wheels(2)
    for t, left, right in ws:
        pipe.on_wheel_state(t, left, right)
    assert pipe.on_landmarks(ws[1][0], ROD_LASER)
    assert pipe.ekf.n_landmarks == 2 and pipe.map_stamp_ns == ws[1][0]


def test_encoder_jump_resyncs_without_moving_the_estimate() -> None:
    ws = _wheels(6)
    clean, _ = _run([("w", t, (l_, r)) for t, l_, r in ws], _cfg())
    jumped_events: list[tuple[str, int, object]] = []
    for k, (t, left, right) in enumerate(ws):
        off = 1000.0 if k >= 3 else 0.0  # counter jumps by 1000 rad before sample 3
        jumped_events.append(("w", t, (left + off, right - off)))
    jumped, pipe = _run(jumped_events, _cfg())
    assert pipe.stats.encoder_resyncs == 1
    assert ("encoder_jump" in {c for c, _ in pipe.drain_warnings()})
    # Up to the jump both agree; the jump interval is not moved; afterwards the motion
    # continues from there (the estimate misses exactly one interval of motion).
    assert np.array_equal(jumped[2].pose, clean[2].pose)
    assert np.allclose(jumped[3].pose, jumped[2].pose, atol=1e-15)
    step_clean = clean[5].pose - clean[4].pose
    step_jumped = jumped[5].pose - jumped[4].pose
    assert np.allclose(step_jumped[2], step_clean[2], atol=1e-12)
    assert np.hypot(*step_jumped[:2]) == pytest.approx(np.hypot(*step_clean[:2]), rel=1e-9)


def test_long_gap_is_predicted_in_bounded_steps() -> None:
    cfg = _cfg(max_predict_step_s=0.1, detection_latency_s=0.0)
    pipe = SlamPipeline(cfg)
    pipe.on_wheel_state(0, 0.0, 0.0)
    est = pipe.on_wheel_state(1000 * MS, 3.0, 6.0)  # 1 s gap, turning
    assert pipe.stats.gap_substeps == 9
    ref = EkfSlam(cfg)
    for _ in range(10):
        ref.predict(0.6, 0.3)
    assert est is not None
    assert np.allclose(est.pose, ref.pose(), atol=1e-14)
    assert np.allclose(est.covariance, ref.pose_covariance(), atol=1e-15)


def test_backwards_time_jump_resets_the_filter() -> None:
    cfg = _cfg(time_jump_reset_s=1.0, initial_x_m=1.0, initial_y_m=2.0, initial_yaw_rad=0.5)
    pipe = SlamPipeline(cfg)
    for t, left, right in _wheels(20):
        pipe.on_wheel_state(t, left, right)
        pipe.on_landmarks(t + 10 * MS, ROD_LASER)
    assert pipe.ekf.n_landmarks > 0
    est = pipe.on_wheel_state(5 * MS, 0.0, 0.0)  # bag looped back to the start
    assert pipe.stats.resets == 1
    assert est is not None and est.stamp_ns == 5 * MS
    assert np.allclose(est.pose, [1.0, 2.0, 0.5]) and pipe.ekf.n_landmarks == 0
    assert any(c == "reset" and "time jumped back" in m for c, m in pipe.drain_warnings())
    nxt = pipe.on_wheel_state(25 * MS, 0.1, 0.1)
    assert nxt is not None and nxt.pose[0] > 1.0  # running again from the initial pose


def test_non_finite_inputs_are_ignored_and_counted() -> None:
    pipe = SlamPipeline(_cfg(detection_latency_s=0.0))
    assert pipe.on_wheel_state(0, math.nan, 0.0) is None
    pipe.on_wheel_state(10 * MS, 0.0, 0.0)
    pipe.on_landmarks(15 * MS, np.array([[3.0, 0.5], [math.inf, 1.0], [math.nan, 0.0]]))
    pipe.on_wheel_state(20 * MS, 0.1, 0.1)
    assert pipe.stats.nonfinite == 3
    assert pipe.ekf.n_landmarks == 1


def test_twist_from_wheel_rates_or_from_increments() -> None:
    pipe = SlamPipeline(_cfg())
    pipe.on_wheel_state(0, 0.0, 0.0, 4.0, 6.0)
    # v = r/2 (wr + wl) = 0.05·10 = 0.5 m/s, w = r/(2s) (wr − wl) = 0.2·2 = 0.4 rad/s
    est = pipe.on_wheel_state(20 * MS, 0.08, 0.12, 4.0, 6.0)
    assert est is not None
    assert est.linear_velocity == pytest.approx(0.5) and est.angular_velocity == pytest.approx(0.4)
    est = pipe.on_wheel_state(40 * MS, 0.16, 0.24)  # no rates: from the increments
    assert est is not None
    assert est.linear_velocity == pytest.approx(0.5) and est.angular_velocity == pytest.approx(0.4)


def test_live_parameter_change_keeps_the_state() -> None:
    pipe = SlamPipeline(_cfg())
    for t, left, right in _wheels(5):
        pipe.on_wheel_state(t, left, right)
    pose = pipe.ekf.pose()
    pipe.set_config(_cfg(range_sigma_m=0.05))
    assert np.array_equal(pipe.ekf.pose(), pose)
    assert pipe.ekf.measurement_covariance()[0, 0] == pytest.approx(0.0025)
