"""Command scheduling (agv_control.trigger): rate cap, watchdog, timer vs pose trigger."""

from __future__ import annotations

import numpy as np
import pytest

from agv_control.trigger import BURST, CommandScheduler, ControlTrigger, RateCap


def test_rate_cap_allows_a_burst_then_refills_at_the_rate() -> None:
    cap = RateCap(100.0, burst=3)
    for _ in range(3):  # three at the same instant
        assert cap.available(1.0)
        cap.take(1.0)
    assert not cap.available(1.0)
    assert not cap.available(1.0 + 0.009)  # 0.9 token after 9 ms at 100 Hz
    assert cap.available(1.0 + 0.010)  # one token after 10 ms
    cap.take(1.010)
    assert not cap.available(1.015)
    # idle for a long time: back to a full burst, never more
    for _ in range(3):
        assert cap.available(100.0)
        cap.take(100.0)
    assert not cap.available(100.0)


def test_rate_cap_ignores_a_clock_that_goes_back() -> None:
    cap = RateCap(10.0, burst=1)
    cap.take(5.0)
    assert not cap.available(4.0)  # going back adds nothing ...
    assert not cap.available(5.05)
    assert cap.available(5.1)  # ... and the refill continues from the latest time


def test_rate_cap_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="rate_hz > 0"):
        RateCap(0.0)
    with pytest.raises(ValueError, match="burst >= 1"):
        RateCap(10.0, burst=0)


def test_timer_trigger_computes_on_every_tick_and_never_on_a_pose() -> None:
    s = CommandScheduler("timer", 50.0, 200.0)
    assert s.trigger is ControlTrigger.TIMER
    assert not s.on_pose(0.0) and not s.pending
    s.commanded(0.0, pose_triggered=False)
    assert s.on_timer(0.001)  # even right after a command: the fixed rate rules


def test_pose_trigger_watchdog_fires_only_after_one_silent_period() -> None:
    s = CommandScheduler("pose", 50.0, 200.0)
    assert s.on_timer(0.0)  # nothing published yet
    assert s.on_pose(0.0)
    s.commanded(0.0, pose_triggered=True)
    assert not s.on_timer(0.019)
    assert s.on_timer(0.020)
    s.commanded(0.020, pose_triggered=False)
    assert not s.on_timer(0.030)


def simulate(pose_times: np.ndarray, t_end: float, rate_hz: float = 50.0,
             max_rate_hz: float = 200.0) -> tuple[list[float], list[float]]:
    """Event-driven run of the node's scheduling (watchdog restarted per command, one-shot
    cap timer). Returns (command times, latency of each pose to the next command)."""
    s = CommandScheduler("pose", rate_hz, max_rate_hz)
    cmds: list[float] = []
    watchdog = 0.0
    cap_timer: float | None = None
    events = sorted([(float(t), "pose") for t in pose_times])
    i, t = 0, 0.0
    while t < t_end:
        candidates = [(watchdog, "watchdog")]
        if cap_timer is not None:
            candidates.append((cap_timer, "cap"))
        if i < len(events):
            candidates.append(events[i])
        t, kind = min(candidates)
        if t >= t_end:
            break
        fire = False
        if kind == "pose":
            i += 1
            fire = s.on_pose(t)
            if not fire and s.pending and cap_timer is None:
                cap_timer = t + s.cap_period_s
        elif kind == "cap":
            cap_timer = None
            fire = s.on_cap_timer(t)
        else:
            watchdog = t + s.period_s  # a periodic timer re-arms itself
            fire = s.on_timer(t)
        if fire:
            s.commanded(t, pose_triggered=kind != "watchdog")
            cmds.append(t)
            watchdog = t + s.period_s  # Timer.reset()
            cap_timer = None  # cancelled: nothing is pending any more
    c = np.array(cmds)
    lat = [float(c[np.searchsorted(c, tp)] - tp) for tp in pose_times
           if np.searchsorted(c, tp) < len(c)]
    return cmds, lat


def test_pose_trigger_answers_each_pose_at_once_at_a_normal_rate() -> None:
    poses = np.arange(200) * 0.01  # 100 Hz
    cmds, lat = simulate(poses, 2.0)
    assert max(lat) == 0.0  # every pose got its command immediately
    assert len(cmds) == len(poses)  # and the watchdog never had to fire


def test_watchdog_keeps_the_rate_when_poses_are_slow() -> None:
    poses = np.arange(0.0, 2.0, 0.1)  # 10 Hz < rate_hz
    cmds, lat = simulate(poses, 2.0)
    gaps = np.diff(cmds)
    assert max(lat) == 0.0
    assert np.max(gaps) <= 0.02 + 1e-12  # never slower than rate_hz
    assert len(cmds) >= 2.0 * 50 - 1


def test_a_pose_flood_is_capped_at_max_rate_hz() -> None:
    rng = np.random.default_rng(3)
    poses = np.sort(rng.uniform(0.0, 1.0, 5000))  # 5 kHz of poses
    cmds, lat = simulate(poses, 1.0)
    assert len(cmds) <= 200 * 1.0 + BURST + 1
    assert len(cmds) >= 200 * 1.0 - 2  # the cap is a rate, not a blockade
    assert max(lat) <= 1.0 / 200 + 1e-9  # a capped pose waits at most one cap period


def test_odometry_plus_corrected_pose_pairs_pass_the_cap_unhindered() -> None:
    """ekf_slam: a pose per joint state (50 Hz) and a scan-corrected one ~2 ms later (25 Hz):
    the pair fits in the burst, neither waits. (Joint states a hair faster than the watchdog:
    at exactly its rate, float round-off lets the watchdog win some races — harmless, one
    extra command, but not what this test counts.)"""
    js = np.arange(100) * 0.0199
    poses = np.sort(np.concatenate([js, js[::2] + 0.002]))
    cmds, lat = simulate(poses, poses[-1] + 0.01)  # end before the watchdog's turn
    assert max(lat) == 0.0 and len(cmds) == len(poses)
