"""SlamPipeline: the timing policy shared by ekf_slam and slam_offline."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agv_msgs_py.diff_drive import wheel_rates_to_twist
from agv_msgs_py.geometry import compose
from agv_msgs_py.robot_description import RobotDescription
from agv_slam.ekf import EkfSlam
from agv_slam.pipeline_io import estimate_transforms, laser_mount_transform
from agv_slam.slam_config import SlamConfig
from agv_slam.slam_pipeline import SlamPipeline
from tests.support import evaluation as ev

MS = 1_000_000  # ns
ROD_LASER = np.array([[3.0, 0.5], [4.0, -1.0]])  # detections in the laser frame

#: Overrides with these names go to the robot description (robot.*).
ROBOT_FIELDS = frozenset(f.name for f in dataclasses.fields(RobotDescription))


def _cfg(**kw: object) -> SlamConfig:
    return ev.slam_config({"landmarks": ev.FIRST_SIGHTING}, **kw)


def _wheels(n: int, dt_ms: int = 20, rate: tuple[float, float] = (5.0, 4.0)
            ) -> list[tuple[int, float, float]]:
    """(stamp_ns, left, right) at constant wheel rates [rad/s] from t = 1 s."""
    return [(1000 * MS + k * dt_ms * MS, rate[1] * k * dt_ms * 1e-3, rate[0] * k * dt_ms * 1e-3)
            for k in range(n)]


def test_detection_between_joint_states_is_applied_at_its_own_stamp() -> None:
    cfg = _cfg(timing__detection_latency_s=0.0)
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


MAP_RODS = np.array([[3.0, 1.0], [4.5, -1.0], [6.0, 2.0]])


def _rods_in_laser(t_ns: int, rate: tuple[float, float] = (5.0, 4.0)) -> np.ndarray:
    """MAP_RODS in the laser frame of the robot driven by :func:`_wheels` for ``t_ns``."""
    c = _cfg()
    v, w = wheel_rates_to_twist(rate[0], rate[1], c.robot.wheel_radius_m, c.robot.half_separation_m)
    t = t_ns * 1e-9
    x, y, th = v / w * math.sin(w * t), v / w * (1.0 - math.cos(w * t)), w * t
    sx, sy = x + math.cos(th) * c.robot.laser_mount_x_m, y + math.sin(th) * c.robot.laser_mount_x_m
    d = MAP_RODS - (sx, sy)
    return np.column_stack([math.cos(th) * d[:, 0] + math.sin(th) * d[:, 1],
                            -math.sin(th) * d[:, 0] + math.cos(th) * d[:, 1]])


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


def _replay(events: list[tuple[str, int, object]], cfg: SlamConfig, offline: bool = False
            ) -> tuple[dict[int, tuple[object, frozenset[int]]], SlamPipeline, int]:
    """Feed events like the node does (after a detection, publish the estimate it released;
    ``offline``: also the superseded ones, as slam_offline).

    Returns, per stamp, the estimate published with it (asserting one at most) and the
    detection stamps delivered before that publication; the pipeline; the number of
    estimates released by a detection.
    """
    pipe = SlamPipeline(cfg)
    last: dict[int, tuple[object, frozenset[int]]] = {}
    seen: set[int] = set()
    released = 0
    for kind, t, payload in events:
        if kind == "w":
            left, right = payload  # type: ignore[misc]
            est = pipe.on_wheel_state(t, left, right)
            late = pipe.superseded_estimate()
            assert pipe.superseded_estimate() is None  # handed out once
            if offline and late is not None:
                assert late.stamp_ns not in last and late.stamp_ns < t
                last[late.stamp_ns] = (late, frozenset(seen))
        else:
            seen.add(t)
            assert pipe.on_landmarks(t, payload)  # type: ignore[arg-type]
            est = pipe.released_estimate()
            released += est is not None
            assert pipe.released_estimate() is None  # handed out once
        if est is not None:
            assert est.stamp_ns not in last, "two estimates with one stamp"
            last[est.stamp_ns] = (est, frozenset(seen))
    return last, pipe, released


def _interleave(ws: list[tuple[int, float, float]], dets: list[tuple[int, np.ndarray]],
                after: list[int]) -> list[tuple[str, int, object]]:
    """Wheel states in order; detection i right after wheel state ``after[i]`` (−1: first)."""
    ev: list[tuple[str, int, object]] = [("d", t, p) for (t, p), k in zip(dets, after,
                                                                          strict=True) if k < 0]
    for k, (t, left, right) in enumerate(ws):
        ev.append(("w", t, (left, right)))
        ev += [("d", td, p) for (td, p), j in zip(dets, after, strict=True) if j == k]
    return ev


def test_estimates_depend_on_stamps_not_on_arrival_order_within_the_latency() -> None:
    """Same events, different interleavings (detections before or after the wheel states
    that follow them, up to ~90 ms late with a 100 ms bound): identical filter and
    identical estimates at every stamp by which all earlier detections had arrived."""
    cfg = _cfg(timing__detection_latency_s=0.1)
    ws = _wheels(70)
    idx = list(range(2, 64, 3))  # detection i lies between ws[idx[i]] and ws[idx[i] + 1]
    noise = np.random.default_rng(7).normal(0.0, 0.01, size=(len(idx), 3, 2))
    dets = [(ws[k][0] + 7 * MS, _rods_in_laser(ws[k][0] + 7 * MS - ws[0][0]) + noise[i])
            for i, k in enumerate(idx)]
    on_time = list(idx)  # delivered before the wheel state after it
    rng = np.random.default_rng(3)
    delays = [int(m) for m in rng.integers(0, 5, size=len(idx))]  # 0-4 wheel states late
    late = [k + m for k, m in zip(idx, delays, strict=True)]
    late = [int(v) for v in np.maximum.accumulate(late)]  # keep the detections in order
    always_late = [k + 4 for k in idx]  # newest is 87 ms past the detection
    ref, p_ref, n_ref = _replay(_interleave(ws, dets, on_time), cfg)
    assert n_ref == 0 and p_ref.stats.detections_applied == len(dets)
    # each detection was in before its wheel state: nothing held — but after the last one,
    # at ws[66], where the next was expected (60 ms on) and never came: dropped at ws[67]
    assert p_ref.stats.estimates_held == p_ref.stats.held_superseded == 1
    assert sorted(ref) == [t for k, (t, _, _) in enumerate(ws) if k != 66]
    assert p_ref.ekf.n_landmarks == 3 and p_ref.stats.observations_updated > 40
    stamps_all = {t for t, _ in dets}
    for after in (late, always_late):
        last, pipe, released = _replay(_interleave(ws, dets, after), cfg)
        assert pipe.stats.late_detections == 0
        assert pipe.stats.detections_applied == len(dets)
        # a wheel state is published once, or held and then released by its detection,
        # or held and dropped because the next wheel state came first
        st = pipe.stats
        assert released == st.estimates_held - st.held_superseded
        assert len(last) == len(ws) - st.held_superseded
        if after is always_late:  # every detection late: nothing waits for one
            assert st.estimates_held == 0 and len(last) == len(ws)
        assert np.array_equal(pipe.ekf.x, p_ref.ekf.x)
        assert np.array_equal(pipe.ekf.P, p_ref.ekf.P)
        compared = 0
        for stamp, (est, seen) in last.items():
            if stamp in ref and {t for t in stamps_all if t <= stamp} <= seen:  # all in
                ref_est = ref[stamp][0]
                assert np.array_equal(est.pose, ref_est.pose), stamp  # type: ignore[attr-defined]
                assert np.array_equal(est.covariance, ref_est.covariance)  # type: ignore[attr-defined]
                compared += 1
        assert compared >= 5  # (with a detection always in flight, only the quiet stamps)
        assert np.array_equal(last[ws[-1][0]][0].pose, ref[ws[-1][0]][0].pose)  # type: ignore[attr-defined]


def test_detection_after_newer_wheel_states_is_applied_at_its_stamp() -> None:
    """55 ms late, before any detection cadence is known: nothing was held for it, so it
    shows in the next wheel state's estimate, identical to an on-time delivery."""
    cfg = _cfg(timing__detection_latency_s=0.1)
    ws = _wheels(9)
    t_det = ws[3][0] + 5 * MS
    on_time, _ = _run([("w", t, (left, right)) for t, left, right in ws[:4]]
                      + [("d", t_det, ROD_LASER)]
                      + [("w", t, (left, right)) for t, left, right in ws[4:]], cfg)
    pipe = SlamPipeline(cfg)
    for t, left, right in ws[:8]:
        before = pipe.on_wheel_state(t, left, right)
    assert pipe.uncommitted_wheel_states == 5  # 100 ms of 20 ms states kept, none later
    assert pipe.on_landmarks(t_det, ROD_LASER)  # 55 ms after its stamp
    assert pipe.released_estimate() is None  # nothing held: ws[7] was published already
    assert pipe.committed_stamp_ns == t_det  # committed exactly up to the detection
    assert pipe.ekf.n_landmarks == 2 and pipe.map_stamp_ns == t_det
    est = pipe.on_wheel_state(*ws[8])
    assert est is not None and est.stamp_ns == ws[8][0]
    assert not np.array_equal(before.covariance, on_time[7].covariance)  # type: ignore[union-attr]
    assert np.array_equal(est.pose, on_time[-1].pose)
    assert np.array_equal(est.covariance, on_time[-1].covariance)


def _sim_events(n: int, det_every: int, skip: frozenset[int] = frozenset(),
                delay: dict[int, int] | None = None) -> tuple[list, list]:
    """The simulator's timing: wheel states every 20 ms, a scan at every ``det_every``-th
    wheel-state stamp, its detections delivered right after that wheel state (or
    ``delay[k]`` wheel states later); scans at the indices in ``skip`` lost.
    Returns (events, the events of the same data with each detection delivered *before*
    its wheel state)."""
    ws = _wheels(n)
    delay = delay or {}
    live: list[tuple[str, int, object]] = []
    first: list[tuple[str, int, object]] = []
    late: dict[int, list[tuple[str, int, object]]] = {}
    for k, (t, left, right) in enumerate(ws):
        det = ("d", t, _rods_in_laser(t - ws[0][0]))
        has_det = k % det_every == 0 and k not in skip
        if has_det:
            first.append(det)
        first.append(("w", t, (left, right)))
        live.append(("w", t, (left, right)))
        live += late.pop(k, [])
        if has_det:
            late.setdefault(k + delay.get(k, 0), []).append(det)
            if delay.get(k, 0) == 0:
                live += late.pop(k)
    return live, first


def test_one_estimate_per_wheel_state_and_the_scan_stamps_come_corrected() -> None:
    """Scans at every second wheel-state stamp, detections arriving just after it (the
    live stack): once the cadence is known (two detections), each scan stamp's estimate
    is held and released by its detection — the estimate a delivery before the wheel state
    gives, bit for bit; the stamps in between are published by their wheel state."""
    cfg = _cfg(timing__detection_latency_s=0.1)
    live, first = _sim_events(40, det_every=2)
    got, pipe, released = _replay(live, cfg)
    ref, _, _ = _replay(first, cfg)
    stamps = [t for kind, t, _ in live if kind == "w"]
    assert sorted(got) == stamps  # every wheel state, once
    scan_stamps = [t for t in stamps[4::2]]  # from the third scan on (cadence from two)
    assert released == pipe.stats.estimates_held == len(scan_stamps)
    assert pipe.stats.held_superseded == 0
    for t in stamps[3:]:  # from the wheel state after the second detection on
        assert np.array_equal(got[t][0].pose, ref[t][0].pose), t  # type: ignore[attr-defined]
        assert np.array_equal(got[t][0].covariance, ref[t][0].covariance)  # type: ignore[attr-defined]
    # start-up: published before its detection (the noise-free scene moves P, not the mean)
    assert not np.array_equal(got[stamps[2]][0].covariance, ref[stamps[2]][0].covariance)


def test_a_lost_scan_drops_one_held_estimate_then_holding_resumes() -> None:
    """The scan at wheel state 10 is lost: its estimate, held, is dropped when wheel state
    11 arrives (the newest wheel state is what matters), nothing is held until the
    cadence is known again, and the estimates stay those of the filter without that scan."""
    cfg = _cfg(timing__detection_latency_s=0.1)
    live, first = _sim_events(30, det_every=2, skip=frozenset({10}))
    got, pipe, released = _replay(live, cfg)
    ref, _, _ = _replay(first, cfg)
    stamps = [t for kind, t, _ in live if kind == "w"]
    assert sorted(got) == [t for k, t in enumerate(stamps) if k != 10]
    assert pipe.stats.held_superseded == 1
    # held: 4, 6, 8, 10 (dropped); 12 is published before its scan (nothing expected), whose
    # interval (80 ms) is two of the one before: the next is expected 40 ms on, 14, 16, ...
    assert pipe.stats.estimates_held == 4 + len(range(14, 30, 2))
    assert released == pipe.stats.estimates_held - 1
    # published before its scan's detections arrived
    assert not np.array_equal(got[stamps[12]][0].covariance, ref[stamps[12]][0].covariance)
    for k in (*range(3, 10), *range(13, 30)):
        t = stamps[k]
        assert np.array_equal(got[t][0].pose, ref[t][0].pose), k  # type: ignore[attr-defined]
        assert np.array_equal(got[t][0].covariance, ref[t][0].covariance), k  # type: ignore[attr-defined]


def test_a_detection_later_than_the_next_wheel_state_is_still_applied() -> None:
    """Detections of the scan at wheel state 12 arrive after wheel state 13: 12 is dropped,
    13 published at once without them, the detection applied at its stamp; a late
    detection stops the holding until one comes in time: 14 is published by its wheel
    state, 16 on are held again. From 15 on the estimates are those of an on-time delivery."""
    cfg = _cfg(timing__detection_latency_s=0.1)
    live, first = _sim_events(30, det_every=2, delay={12: 1})
    got, pipe, released = _replay(live, cfg)
    ref, _, _ = _replay(first, cfg)
    stamps = [t for kind, t, _ in live if kind == "w"]
    assert sorted(got) == [t for k, t in enumerate(stamps) if k != 12]
    assert pipe.stats.held_superseded == 1 and pipe.stats.late_detections == 0
    assert pipe.stats.estimates_held == len([4, 6, 8, 10, 12]) + len(range(16, 30, 2))
    offline, _, _ = _replay(live, cfg, offline=True)  # slam_offline: 12 as predicted
    assert sorted(offline) == stamps
    assert all(np.array_equal(offline[t][0].pose, got[t][0].pose) for t in got)  # type: ignore[attr-defined]
    assert released == pipe.stats.estimates_held - 1
    for k in (13, 14):
        assert not np.array_equal(got[stamps[k]][0].covariance, ref[stamps[k]][0].covariance)
    for t in stamps[15:]:
        assert np.array_equal(got[t][0].pose, ref[t][0].pose), t  # type: ignore[attr-defined]
        assert np.array_equal(got[t][0].covariance, ref[t][0].covariance)  # type: ignore[attr-defined]


def test_detections_beyond_the_latency_bound_or_out_of_order_are_dropped() -> None:
    cfg = _cfg(timing__detection_latency_s=0.05)
    pipe = SlamPipeline(cfg)
    ws = _wheels(10)
    for t, left, right in ws:
        pipe.on_wheel_state(t, left, right)
    newest = ws[-1][0]
    assert pipe.uncommitted_wheel_states <= 3  # eager commits behind the bound
    assert not pipe.on_landmarks(newest - 60 * MS, ROD_LASER)  # older than the bound
    assert pipe.stats.late_detections == 1
    assert pipe.on_landmarks(newest - 30 * MS, ROD_LASER)  # inside it: applied now
    assert not pipe.on_landmarks(newest - 40 * MS, ROD_LASER)  # before the applied one
    assert pipe.stats.late_detections == 2
    assert not pipe.on_landmarks(newest - 30 * MS, ROD_LASER)  # the applied stamp again
    assert pipe.stats.duplicate_stamps == 1
    assert pipe.stats.detections_applied == 1


def test_published_estimate_is_the_committed_filter_propagated() -> None:
    """With latency, the estimate at t equals a zero-latency filter (no detections)."""
    ws = _wheels(30, rate=(6.0, 3.0))
    lag, _ = _run([("w", t, (l_, r)) for t, l_, r in ws], _cfg(timing__detection_latency_s=0.1))
    now, _ = _run([("w", t, (l_, r)) for t, l_, r in ws], _cfg(timing__detection_latency_s=0.0))
    for a, b in zip(lag, now, strict=True):
        assert np.allclose(a.pose, b.pose, atol=1e-14)
        assert np.allclose(a.covariance, b.covariance, atol=1e-15)


def test_late_and_duplicate_messages_follow_the_policy() -> None:
    pipe = SlamPipeline(_cfg(timing__detection_latency_s=0.0))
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
    pipe = SlamPipeline(_cfg(timing__detection_latency_s=0.0))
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
    cfg = _cfg(timing__max_predict_step_s=0.1, timing__detection_latency_s=0.0)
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
    cfg = _cfg(timing__time_jump_reset_s=1.0, initial_x_m=1.0, initial_y_m=2.0, initial_yaw_rad=0.5)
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
    pipe = SlamPipeline(_cfg(timing__detection_latency_s=0.0))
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
    pipe.set_config(_cfg(noise__range_sigma_m=0.05))
    assert np.array_equal(pipe.ekf.pose(), pose)
    assert pipe.ekf.measurement_covariance()[0, 0] == pytest.approx(0.0025)


def test_scans_between_wheel_states_hold_only_the_wheel_states_they_precede_unseen() -> None:
    """A 75 Hz LMS with 50 Hz wheel states, detections 2 ms after their stamp: a scan
    delivered before the wheel state after it is applied inside that wheel state's call
    (nothing held); only the wheel states sharing a stamp with a scan (every 40 ms) wait
    for it. Every estimate is the one of the stamp-ordered delivery."""
    cfg = _cfg(timing__detection_latency_s=0.1)
    ws = _wheels(40)
    t0 = ws[0][0]
    dets = [t0 + round(k * 40 * MS / 3) for k in range(59)]  # the last (773 ms) before ws[-1]
    arrivals = [(t, 0, ("w", t, (left, right))) for t, left, right in ws]
    arrivals += [(t + 2 * MS, 1, ("d", t, _rods_in_laser(t - t0))) for t in dets]
    live = [ev for _, _, ev in sorted(arrivals, key=lambda a: (a[0], a[1]))]
    in_order = [ev for _, _, ev in sorted(arrivals, key=lambda a: (a[2][1], -a[1]))]
    got, pipe, released = _replay(live, cfg)
    ref, _, _ = _replay(in_order, cfg)
    assert sorted(got) == [t for t, _, _ in ws] and pipe.stats.held_superseded == 0
    held = [t for t, _, _ in ws[2:] if t in set(dets)]  # from the second 40 ms on
    assert released == pipe.stats.estimates_held == len(held) == 19
    for t, _, _ in ws[2:]:
        assert np.array_equal(got[t][0].pose, ref[t][0].pose), t  # type: ignore[attr-defined]
        assert np.array_equal(got[t][0].covariance, ref[t][0].covariance)  # type: ignore[attr-defined]


def test_joint_states_at_the_scan_rate_release_every_scan_in_its_own_callback() -> None:
    """A 75 Hz LMS with joint states at 75 Hz on the same stamps (the simulator's
    ``joint_states_rate_hz`` = the LMS rate), each detection 2 ms after its joint state:
    from the second scan on (the cadence is learnt from two), every joint state is held
    and handed out by its own detection's callback — no scan waits for a later joint
    state, none is superseded — and the estimates equal the stamp-ordered delivery."""
    cfg = _cfg(timing__detection_latency_s=0.1)
    period_ms = 40 / 3
    ws = [(1000 * MS + round(k * period_ms * MS), 4.0 * k * period_ms * 1e-3,
           5.0 * k * period_ms * 1e-3) for k in range(60)]
    t0 = ws[0][0]
    arrivals = [(t, 0, ("w", t, (left, right))) for t, left, right in ws]
    arrivals += [(t + 2 * MS, 1, ("d", t, _rods_in_laser(t - t0))) for t, _, _ in ws[1:]]
    live = [ev for _, _, ev in sorted(arrivals, key=lambda a: (a[0], a[1]))]
    in_order = [ev for _, _, ev in sorted(arrivals, key=lambda a: (a[2][1], -a[1]))]
    got, pipe, released = _replay(live, cfg)
    ref, _, _ = _replay(in_order, cfg)
    assert sorted(got) == [t for t, _, _ in ws]
    assert pipe.stats.held_superseded == 0
    assert released == pipe.stats.estimates_held == len(ws) - 3  # all but the first three
    for t, _, _ in ws[3:]:
        assert t in got[t][1]  # published after the detection of its own stamp
        assert np.array_equal(got[t][0].pose, ref[t][0].pose), t  # type: ignore[attr-defined]
        assert np.array_equal(got[t][0].covariance, ref[t][0].covariance)  # type: ignore[attr-defined]


# --- dead reckoning and the REP 105 transforms --------------------------------------------
def test_odom_pose_is_dead_reckoning_from_the_first_wheel_state() -> None:
    """Constant wheel rates: odom → base_link is the exact arc from the odom origin, whatever
    the initial pose in map; without detections map → odom stays that initial pose."""
    cfg = _cfg(initial_x_m=2.0, initial_y_m=-1.0, initial_yaw_rad=0.7)
    v, w = wheel_rates_to_twist(5.0, 4.0, cfg.robot.wheel_radius_m, cfg.robot.half_separation_m)
    ests = [e for e in _run([("w", t, (l_, r)) for t, l_, r in _wheels(50)], cfg)[0]]
    assert np.array_equal(ests[0].odom_pose, np.zeros(3))
    for k, est in enumerate(ests):
        t = k * 0.02
        arc = (v / w * math.sin(w * t), v / w * (1.0 - math.cos(w * t)), w * t)
        assert np.allclose(est.odom_pose, arc, atol=1e-12)
        mo, ob = estimate_transforms(est, cfg)
        assert np.allclose(mo.pose, (2.0, -1.0, 0.7), atol=1e-12)
        assert mo.stamp_ns == est.stamp_ns + round(cfg.timing.transform_tolerance_s * 1e9)
        assert ob.stamp_ns == est.stamp_ns and ob.pose == tuple(est.odom_pose)


def test_detections_move_map_to_odom_not_the_dead_reckoning() -> None:
    cfg = _cfg(timing__detection_latency_s=0.0)
    events: list[tuple[str, int, object]] = []
    for t, left, right in _wheels(40):
        events.append(("w", t, (left, right)))
        # The robot really drives 5 % faster than its encoders say (a wheel radius off).
        events.append(("d", t, _rods_in_laser(t - 1000 * MS, rate=(5.25, 4.2))))
    last, pipe, corrected = _replay(events, cfg)
    dead = [e for e, _ in last.values()]
    assert corrected > 0
    plain = _run([("w", t, (l_, r)) for t, l_, r in _wheels(40)], cfg)[0]
    for est, ref in zip(dead, plain, strict=True):
        assert np.allclose(est.odom_pose, ref.odom_pose, atol=0.0)  # untouched by updates
        mo, ob = estimate_transforms(est, cfg)
        assert np.allclose(compose(mo.pose, ob.pose), est.pose, atol=1e-12)
    # map → odom is the correction: the SLAM pose is nearer the true arc than dead reckoning.
    c = _cfg()
    v, w = wheel_rates_to_twist(5.25, 4.2, c.robot.wheel_radius_m, c.robot.half_separation_m)
    t = (dead[-1].stamp_ns - 1000 * MS) * 1e-9
    truth = np.array([v / w * math.sin(w * t), v / w * (1.0 - math.cos(w * t))])
    assert np.hypot(*estimate_transforms(dead[-1], cfg)[0].pose[:2]) > 1e-3
    assert np.hypot(*(dead[-1].pose[:2] - truth)) < np.hypot(*(dead[-1].odom_pose[:2] - truth))


def test_reset_restarts_the_odom_frame() -> None:
    pipe = SlamPipeline(_cfg(timing__time_jump_reset_s=1.0))
    for t, left, right in _wheels(20):
        pipe.on_wheel_state(t, left, right)
    est = pipe.on_wheel_state(5 * MS, 7.0, 9.0)  # bag looped back
    assert pipe.stats.resets == 1 and est is not None
    assert np.array_equal(est.odom_pose, np.zeros(3))


def test_laser_mount_transform_is_the_mount_parameters() -> None:
    cfg = _cfg(laser_mount_x_m=0.3, laser_mount_y_m=-0.1, laser_mount_yaw_rad=0.2)
    t = laser_mount_transform(cfg, 42)
    assert (t.stamp_ns, t.parent, t.child, t.pose) == (42, "base_link", "laser", (0.3, -0.1, 0.2))
    assert laser_mount_transform(_cfg(laser_frame="")).child == "laser"
