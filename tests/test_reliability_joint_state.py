"""ekf_slam as a real process: broken /joint_states are skipped or resynchronized, no jump.

Design notes: ``docs/design.md`` (tests/test_reliability_joint_state.py).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

from agv_msgs_py import conventions as cv
from agv_msgs_py.conversions import make_joint_state, odometry_to_planar

pytestmark = pytest.mark.integration

START_TIMEOUT_S = 30.0  # wall: process start + discovery on a loaded machine
STEP_NS = 20_000_000
STEP_RAD = 0.1  # per wheel per step: 0.01 m per step at r = 0.1 m
NAMES = [cv.LEFT_WHEEL_JOINT, cv.RIGHT_WHEEL_JOINT]


class WheelFeed:
    """Publishes joint states and waits for the /slam/odom answer of each good one."""

    def __init__(self, probe: Any) -> None:
        self.probe = probe
        self.pub = probe.publisher(cv.TOPIC_JOINT_STATES, JointState)
        self.t_ns = 1_000_000_000
        self.phi = 0.0
        self.offset = 0.0  # encoder counter offset (reset / wrap)

    def odom_at(self, stamp_ns: int) -> list[Any]:
        return [p for p in (odometry_to_planar(m) for m in self.probe.messages(cv.TOPIC_SLAM_ODOM))
                if p.stamp_ns == stamp_ns]

    def good(self, timeout_s: float = 10.0) -> Any:
        """One good step; returns the estimate for it."""
        self.t_ns += STEP_NS
        self.phi += STEP_RAD
        p = self.phi + self.offset
        self.pub.publish(make_joint_state(self.t_ns, NAMES, [p, p], [5.0, 5.0]))
        t = self.t_ns
        self.probe.wait_for(lambda: bool(self.odom_at(t)), timeout_s, f"/slam/odom at {t}")
        return self.odom_at(t)[0]

    def prime(self, timeout_s: float) -> Any:
        """Good steps every 0.5 s until one is answered; returns that estimate. The first
        step may be published before both ends of /joint_states and /slam/odom are matched,
        and its answer is then lost."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return self.good(min(0.5, max(deadline - time.monotonic(), 0.01)))
            except AssertionError:
                if time.monotonic() >= deadline:
                    raise

    def raw(self, msg: JointState) -> None:
        self.pub.publish(msg)


def wait_log(probe: Any, proc: Any, cause: str, timeout_s: float = 10.0) -> None:
    probe.wait_for(lambda: f"[{cause}]" in proc.log_text(), timeout_s, f"'[{cause}]' logged")


def test_broken_joint_states_are_skipped_or_resynced_without_a_jump(launch: Any,
                                                                    probe: Any) -> None:
    probe.watch(cv.TOPIC_SLAM_ODOM, Odometry)
    feed = WheelFeed(probe)
    proc = launch("agv_slam", "ekf_slam")
    probe.wait_for(lambda: probe.node.count_subscribers(cv.TOPIC_JOINT_STATES) >= 1,
                   START_TIMEOUT_S, "ekf_slam subscribed to /joint_states")
    probe.wait_for(lambda: probe.node.count_publishers(cv.TOPIC_SLAM_ODOM) >= 1,
                   START_TIMEOUT_S, "ekf_slam's /slam/odom publisher matched")
    first = feed.prime(START_TIMEOUT_S)
    poses = [first]
    for _ in range(5):
        poses.append(feed.good())
    n_odom = len(probe.messages(cv.TOPIC_SLAM_ODOM))

    def bad(names: list[str], positions: list[float], stamp_ns: int | None = None) -> JointState:
        return make_joint_state(feed.t_ns + STEP_NS if stamp_ns is None else stamp_ns, names,
                                positions)

    p = feed.phi + STEP_RAD
    # each broken message, then a good one that must be answered
    broken = [
        (bad(["left_wheel", "right_wheel"], [p, p]), "bad_joint_states"),   # renamed
        (bad([cv.LEFT_WHEEL_JOINT], [p]), "bad_joint_states"),              # one missing
        (bad(NAMES + ["caster"], [p, p]), "bad_joint_states"),              # short positions
        (bad(NAMES, [math.nan, p]), "nonfinite"),                           # NaN position
        (bad(NAMES, [p, math.inf]), "nonfinite"),                           # inf position
        (bad(NAMES, [p + 5.0, p + 5.0], stamp_ns=feed.t_ns), None),         # duplicate stamp
    ]
    for msg, cause in broken:
        feed.raw(msg)
        poses.append(feed.good())
        if cause:
            wait_log(probe, proc, cause)
    # the skipped messages produced no estimate: one answer per good message only
    assert len(probe.messages(cv.TOPIC_SLAM_ODOM)) == n_odom + len(broken)

    # encoder counter reset to 0 (driver restart), then a jump by 2^16 ticks (wrap)
    feed.offset = -feed.phi
    poses.append(feed.good())
    wait_log(probe, proc, "encoder_jump")
    for _ in range(3):
        poses.append(feed.good())
    feed.offset += 65536 * 2.0 * math.pi / 4096.0
    for _ in range(4):
        poses.append(feed.good())

    # the estimate is the straight line: 1 cm per good step, never a jump
    x = np.array([q.pose[0] for q in poses])
    steps = np.diff(x)
    assert np.all(np.isfinite(x)) and np.all(np.abs([q.pose[1] for q in poses]) < 1e-6)
    resyncs = steps < 0.005  # the two resynchronized steps do not move the estimate
    assert 1 <= int(resyncs.sum()) <= 2, steps
    assert np.allclose(steps[~resyncs], STEP_RAD * 0.1, atol=1e-6), steps
    assert np.all(steps >= -1e-9) and steps.max() <= 0.0100001
    assert proc.alive
    log = proc.log_text()
    for cause in ("bad_joint_states", "nonfinite", "encoder_jump"):
        assert log.count(f"[{cause}]") == 1, (cause, log)  # once per cause (throttled)
    print(f"\njoint_states: {len(poses)} good answered, x = {x[-1]:.3f} m after "
          f"{len(poses) - 1} steps; warnings once per cause")
