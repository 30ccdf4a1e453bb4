"""Safety that does not trust the estimator: each trigger, the re-join, and the overload loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agv_control.safety import (
    ErrorAllowance,
    Fault,
    LatencyWindow,
    pose_jump,
    rate_limited,
    time_scale_for_latency,
)
from agv_control.tracker_core import PoseSample, Status, TrackerConfig, TrackerCore
from agv_msgs_py.diff_drive import unicycle_arc

DT = 0.02
ZERO_COV = np.zeros((3, 3))


def sample(t: float, pose: np.ndarray, v: float = 0.0, w: float = 0.0,
           received: float | None = None) -> PoseSample:
    return PoseSample(t, np.asarray(pose, dtype=float), ZERO_COV, v, w, received_s=received)


def line_core(**changes: object) -> TrackerCore:
    return TrackerCore(TrackerConfig(**{"trajectory": "line", "length_m": 20.0,  # type: ignore[arg-type]
                                        "feedforward_lead_s": 0.0, **changes}))


def cruise(core: TrackerCore, t: float, seconds: float) -> float:
    """Feed poses exactly on the reference for ``seconds``; returns the time after."""
    for _ in range(round(seconds / DT)):
        out = core.step(t)
        assert out is not None
        core.on_pose(sample(t, out.reference.pose, out.reference.v, out.reference.w))
        t = round(t + DT, 9)
    return t


def hold_until_rejoined(core: TrackerCore, t: float, pose: np.ndarray, limit_s: float = 5.0
                        ) -> tuple[float, list[Status]]:
    """Feed a pose at rest until the core tracks again; returns (time, statuses seen)."""
    seen = []
    t0 = t
    while t - t0 < limit_s:
        core.on_pose(sample(t, pose))
        out = core.step(t)
        assert out is not None
        seen.append(out.status)
        if out.status is Status.TRACKING:
            return t, seen
        assert (out.v, out.w) == (0.0, 0.0)
        t = round(t + DT, 9)
    return t, seen


# --- the pure checks -------------------------------------------------------------------------
def test_pose_jump_is_measured_against_the_own_twist() -> None:
    prev = np.array([1.0, 2.0, 0.0])
    # moving at 0.5 m/s for 0.1 s: 5 cm ahead is no jump
    assert pose_jump(prev, 0.5, 0.0, 0.1, [1.05, 2.0, 0.0]) == pytest.approx((0.0, 0.0))
    # on a quarter circle of radius 1 (V = 1, ω = 1 for π/2 s) the arc end is no jump
    d_pos, d_yaw = pose_jump([0.0, 0.0, 0.0], 1.0, 1.0, math.pi / 2, [1.0, 1.0, math.pi / 2])
    assert d_pos == pytest.approx(0.0, abs=1e-12) and d_yaw == pytest.approx(0.0, abs=1e-12)
    # standing still, a pose 0.3 m to the side and turned by 0.1 rad is a 0.3 m / 0.1 rad jump
    assert pose_jump(prev, 0.0, 0.0, 0.02, [1.0, 2.3, 0.1]) == pytest.approx((0.3, 0.1))
    # headings wrap: +π − 0.05 against −π + 0.05 is 0.1 rad apart
    assert pose_jump([0, 0, math.pi - 0.05], 0.0, 0.0, 0.0, [0, 0, -math.pi + 0.05])[1] \
        == pytest.approx(0.1)


def test_error_allowance_follows_a_converging_error_and_trips_a_growing_one() -> None:
    a = ErrorAllowance(limit=0.15, margin=0.075)
    assert not a.exceeded(0.4)  # a re-join 0.4 m off: bound 0.475
    assert a.bound == pytest.approx(0.475)
    assert not a.exceeded(0.3) and a.bound == pytest.approx(0.375)  # converging: tightens
    assert a.exceeded(0.38)  # grew by more than the margin above its lowest value
    a.rejoin()
    assert not a.exceeded(0.01) and a.bound == pytest.approx(0.15)  # inside: the limit
    assert not a.exceeded(0.149) and a.exceeded(0.151)
    off = ErrorAllowance(limit=0.0, margin=0.0)
    assert not off.exceeded(1e9)


def test_latency_window_keeps_the_largest_of_the_window() -> None:
    w = LatencyWindow(2.0)
    assert w.maximum(0.0) == 0.0
    for t, lat in ((0.0, 0.1), (0.5, 0.4), (1.0, 0.2), (2.2, 0.05)):
        w.add(t, lat)
    assert w.maximum(2.2) == pytest.approx(0.4)  # 0.5 s is still in the window at 2.2 s
    assert w.maximum(2.6) == pytest.approx(0.2)  # 0.5 s left it, 1.0 s not yet
    assert w.maximum(3.1) == pytest.approx(0.05)


def test_time_scale_and_rate_limit() -> None:
    assert time_scale_for_latency(0.1, 0.15) == 1.0
    assert time_scale_for_latency(0.6, 0.15) == pytest.approx(0.25)
    assert time_scale_for_latency(5.0, 0.0) == 1.0  # disabled
    assert rate_limited(1.0, 0.25, 0.1, up_per_s=0.5, down_per_s=2.0) == pytest.approx(0.8)
    assert rate_limited(0.25, 1.0, 0.1, up_per_s=0.5, down_per_s=2.0) == pytest.approx(0.3)
    assert rate_limited(0.9, 1.0, 1.0, up_per_s=0.5, down_per_s=2.0) == 1.0


# --- each trigger through the core -------------------------------------------------------------
def test_following_error_latches_a_stop_and_rejoins_from_rest() -> None:
    core = line_core()
    t = cruise(core, 0.0, 4.0)
    # the AGV stops following: its pose stays put while the reference runs on
    stuck = core.trajectory.sample(core._tau).pose  # noqa: SLF001
    outs = []
    for _ in range(100):
        core.on_pose(sample(t, stuck, 0.5, 0.0))
        out = core.step(t)
        assert out is not None
        outs.append(out)
        t = round(t + DT, 9)
        if out.status is Status.FAULT:
            break
    fault = outs[-1]
    assert fault.status is Status.FAULT and fault.cause == Fault.FOLLOWING_ERROR
    assert (fault.v, fault.w) == (0.0, 0.0)
    assert fault.error is not None and math.hypot(*fault.error[:2]) > 0.15
    assert all(o.status is Status.TRACKING for o in outs[:-1])
    assert math.hypot(*outs[-2].error[:2]) <= 0.15  # type: ignore[index]
    paused = fault.trajectory_time_s
    # at rest where it stopped (0.15 m behind the paused reference): held for resume_delay_s,
    # then the reference re-joins at the nearest point ahead, from rest (V_r ≈ 0)
    t_rest = t
    t, seen = hold_until_rejoined(core, t, stuck)
    assert seen[-1] is Status.TRACKING and Status.FAULT in seen
    assert t - t_rest == pytest.approx(core.config.resume_delay_s, abs=2 * DT)
    out = core.step(round(t + DT, 9))
    assert out is not None and out.status is Status.TRACKING
    assert paused - 2.0 <= out.trajectory_time_s <= paused  # where it stands, behind
    assert out.error is not None and abs(out.error[0]) < 0.01  # re-joined where it stands
    assert out.reference.v < 0.01  # from rest


def test_a_moving_agv_is_not_rejoined_until_it_stands_still() -> None:
    core = line_core()
    t = cruise(core, 0.0, 4.0)
    here = core.trajectory.sample(core._tau).pose  # noqa: SLF001
    core.on_pose(sample(t, here + [0.0, 0.3, 0.0], 0.5, 0.0))  # a 0.3 m sideways jump
    out = core.step(t)
    assert out is not None and out.status is Status.FAULT and out.cause == Fault.POSE_JUMP
    for _ in range(100):  # 2 s: still rolling at 0.3 m/s -> held
        t = round(t + DT, 9)
        core.on_pose(sample(t, here + [0.0, 0.3, 0.0], 0.3, 0.0))
        out = core.step(t)
        assert out is not None and out.status is Status.FAULT and (out.v, out.w) == (0.0, 0.0)


def test_pose_jump_latches_and_a_consistent_pose_rejoins() -> None:
    core = line_core()
    t = cruise(core, 0.0, 4.0)
    here = core.trajectory.sample(core._tau).pose  # noqa: SLF001
    jumped = here + np.array([0.0, 0.25, 0.0])
    assert core.on_pose(sample(t, jumped, 0.5, 0.0)) is Status.FAULT
    out = core.step(t)
    assert out is not None and out.status is Status.FAULT and out.cause == Fault.POSE_JUMP
    assert "jumped 0.250 m" in out.detail
    t, seen = hold_until_rejoined(core, round(t + DT, 9), jumped)
    assert seen[-1] is Status.TRACKING  # 0.25 m off the line is within max_rejoin_offset_m


def test_estimator_error_stops_until_it_reports_ok_again() -> None:
    core = line_core()
    t = cruise(core, 0.0, 4.0)
    here = core.trajectory.sample(core._tau).pose  # noqa: SLF001
    core.on_estimator_status(2, "NIS above its bound")
    for _ in range(100):  # 2 s of good poses: held while the estimator says ERROR
        core.on_pose(sample(t, here))
        out = core.step(t)
        assert out is not None and out.status is Status.FAULT
        assert out.cause == Fault.ESTIMATOR and "NIS above its bound" in out.detail
        assert (out.v, out.w) == (0.0, 0.0)
        t = round(t + DT, 9)
    core.on_estimator_status(0, "ok")
    t_ok = t
    t, seen = hold_until_rejoined(core, t, here)
    assert seen[-1] is Status.TRACKING and t - t_ok < core.config.resume_delay_s + 2 * DT


def test_off_path_holds_until_the_agv_is_brought_back() -> None:
    core = line_core()
    t = cruise(core, 0.0, 4.0)
    here = core.trajectory.sample(core._tau).pose  # noqa: SLF001
    far = here + np.array([0.0, 1.2, 0.0])
    core.on_pose(sample(t, far))  # a jump, then standing 1.2 m beside the line
    t, seen = hold_until_rejoined(core, t, far, limit_s=3.0)
    assert Status.TRACKING not in seen
    out = core.step(round(t + DT, 9))
    assert out is not None and out.status is Status.FAULT and out.cause == Fault.OFF_PATH
    assert "1.20 m from the trajectory" in out.detail
    # pushed back next to the line (no jump check after a long gap): re-joins
    t = round(t + 1.0, 9)
    t, seen = hold_until_rejoined(core, t, here + np.array([0.3, 0.1, 0.0]))
    assert seen[-1] is Status.TRACKING


def test_a_start_far_from_the_trajectory_is_refused() -> None:
    core = line_core()
    core.on_pose(sample(0.0, [0.0, 2.0, 0.0]))
    out = core.step(0.0)
    assert out is not None and out.status is Status.FAULT and out.cause == Fault.OFF_PATH
    assert (out.v, out.w) == (0.0, 0.0)


# --- the overload input: late, bunched poses and late commands ------------------------------------
def delayed_loop(cfg: TrackerConfig, pose_delay_s: float, cmd_delay_s: float, bunch_s: float,
                 t_end: float = 40.0, dt: float = 0.01) -> tuple[float, float, TrackerCore]:
    """Closed loop on the demo loop with what the soak at 5x on two cores delivered.

    Poses are measured every 20 ms and reach the tracker ``pose_delay_s`` late in bunches
    every ``bunch_s`` (a starved executor); each command acts ``cmd_delay_s`` after it was
    computed; the drive is a first-order lag of 50 ms. Returns (max true |e| while moving
    [m], final trajectory time [s], core).
    """
    core = TrackerCore(cfg)
    pose = np.array(core.trajectory.start_pose(), dtype=float)
    v = w = 0.0
    measured: list[tuple[float, np.ndarray, float, float]] = []
    in_flight: list[tuple[float, float, float]] = []
    cmd = (0.0, 0.0)
    delivered = 0
    t = next_measure = next_delivery = 0.0
    worst = 0.0
    while t < t_end:
        if t >= next_measure - 1e-9:
            measured.append((t, pose.copy(), v, w))
            next_measure += 0.02
        if t >= next_delivery - 1e-9:
            next_delivery += bunch_s
            ready = [m for m in measured if m[0] <= t - pose_delay_s]
            for stamp, p, mv, mw in ready[delivered:]:
                core.on_pose(PoseSample(stamp, p, ZERO_COV, mv, mw, received_s=t))
                out = core.step(t)
                if out is not None:
                    in_flight.append((t + cmd_delay_s, out.v, out.w))
            delivered = len(ready)
        while in_flight and in_flight[0][0] <= t:
            cmd = in_flight.pop(0)[1:]
        a = dt / 0.05
        v += a * (cmd[0] - v)
        w += a * (cmd[1] - w)
        pose = unicycle_arc(pose, v, w, dt)
        ref = core.trajectory.sample(core._tau)  # noqa: SLF001
        if abs(v) > 0.02:
            worst = max(worst, math.hypot(ref.x - pose[0], ref.y - pose[1]))
        t += dt
    return worst, core._tau, core  # noqa: SLF001


def test_late_bunched_poses_diverge_without_the_overload_scaling() -> None:
    """The soak's failure, reproduced on the core: 0.6–0.85 s of loop delay, no guard."""
    unguarded = TrackerConfig(pose_timeout_s=1.6667, latency_budget_s=0.0,
                              max_following_error_m=0.0, max_heading_error_rad=0.0,
                              max_pose_jump_m=0.0, max_pose_jump_rad=0.0)
    worst, _, _ = delayed_loop(unguarded, 0.4, 0.2, 0.25)
    assert worst > 1.0  # metres off the path, still driving


@pytest.mark.parametrize(("pose_delay_s", "cmd_delay_s", "bunch_s", "bound_m"),
                         [(0.2, 0.1, 0.1, 0.05), (0.4, 0.2, 0.25, 0.05), (0.6, 0.3, 0.5, 0.3)])
def test_overload_slows_the_closed_loop_and_keeps_it_on_the_path(
        pose_delay_s: float, cmd_delay_s: float, bunch_s: float, bound_m: float) -> None:
    """With up to 1.4 s of loop delay (one command per 0.5 s) the AGV stays within 0.3 m."""
    cfg = TrackerConfig(pose_timeout_s=1.6667)  # the soak's old scaled timeout: no stale stops
    worst, tau, core = delayed_loop(cfg, pose_delay_s, cmd_delay_s, bunch_s)
    latency = pose_delay_s + bunch_s
    assert worst <= bound_m
    assert core._time_scale == pytest.approx(cfg.latency_budget_s / latency, rel=0.15)  # noqa: SLF001
    assert tau > 2.0  # it still makes progress
    # at the stack's pose_timeout_s = 0.5 s poses that old stop it too: it stays as close
    if latency > 0.5:
        worst, _, _ = delayed_loop(TrackerConfig(pose_timeout_s=0.5), pose_delay_s,
                                   cmd_delay_s, bunch_s, t_end=20.0)
        assert worst <= bound_m


def test_faults_in_a_row_back_off_the_resume_delay() -> None:
    """A blocked AGV: each re-join trips again, and each fault in a row doubles the delay."""
    core = line_core()
    t = cruise(core, 0.0, 4.0)
    stuck = core.trajectory.sample(core._tau).pose  # noqa: SLF001
    delays = []
    t_fault = None
    while len(delays) < 4 and t < 60.0:
        core.on_pose(sample(t, stuck))
        out = core.step(t)
        assert out is not None
        if out.status is Status.FAULT and t_fault is None:
            t_fault = t
        elif out.status is Status.TRACKING and t_fault is not None:
            delays.append(round(t - t_fault, 2))
            t_fault = None
        t = round(t + DT, 9)
    base = core.config.resume_delay_s
    assert delays == pytest.approx([base, 2 * base, 4 * base, 8 * base], abs=2 * DT)
