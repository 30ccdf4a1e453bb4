"""ekf_slam as a real process: stamps that go backwards (bag loop) and a long pause.

Design notes: ``docs/design.md`` (tests/test_reliability_time.py).
"""

from __future__ import annotations

import contextlib
import time
from typing import Any

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

from agv_msgs_py import conventions as cv
from agv_msgs_py.conversions import make_joint_state, odometry_to_planar

pytestmark = pytest.mark.integration

START_TIMEOUT_S = 30.0
NAMES = [cv.LEFT_WHEEL_JOINT, cv.RIGHT_WHEEL_JOINT]
INITIAL = {"initial_x_m": 1.0, "initial_y_m": -3.0, "initial_yaw_rad": 0.0}


def test_bag_loop_resets_and_a_long_pause_is_predicted_in_steps(launch: Any, probe: Any
                                                                 ) -> None:
    probe.watch(cv.TOPIC_SLAM_ODOM, Odometry)
    pub = probe.publisher(cv.TOPIC_JOINT_STATES, JointState)
    proc = launch("agv_slam", "ekf_slam", params=INITIAL)
    probe.wait_for(lambda: probe.node.count_subscribers(cv.TOPIC_JOINT_STATES) >= 1,
                   START_TIMEOUT_S, "ekf_slam subscribed")
    # and its answer can reach the probe: each /slam/odom below is published once
    probe.wait_for(lambda: probe.node.count_publishers(cv.TOPIC_SLAM_ODOM) >= 1,
                   START_TIMEOUT_S, "ekf_slam's /slam/odom publisher matched")

    def send(t_ns: int, phi: float, answered: bool = True) -> Any:
        pub.publish(make_joint_state(t_ns, NAMES, [phi, phi]))
        if not answered:
            return None

        def got() -> list[Any]:
            return [p for p in map(odometry_to_planar, probe.messages(cv.TOPIC_SLAM_ODOM))
                    if p.stamp_ns == t_ns]
        probe.wait_for(lambda: bool(got()), START_TIMEOUT_S, f"/slam/odom at {t_ns}")
        return got()[-1]

    # the first joint state only sets the reference; DDS matching completes on each side in
    # its own time, so states at earlier stamps (wheels still) are sent until one is
    # answered: from then on each is delivered and each /slam/odom reaches the probe
    k, deadline = 0, time.monotonic() + START_TIMEOUT_S
    while not probe.messages(cv.TOPIC_SLAM_ODOM):
        assert time.monotonic() < deadline, "no /slam/odom for the warm-up joint states"
        pub.publish(make_joint_state(9_000_000_000 + 20_000_000 * k, NAMES, [0.1, 0.1]))
        k += 1
        with contextlib.suppress(AssertionError):
            probe.wait_for(lambda: bool(probe.messages(cv.TOPIC_SLAM_ODOM)), 0.5, "warm-up")
    assert 9_000_000_000 + 20_000_000 * k < 10_020_000_000

    t, phi = 10_000_000_000, 0.0
    for _ in range(50):  # 1 s straight at 0.5 m/s (from the warm-up's angle, 0.1 rad)
        t += 20_000_000
        phi += 0.1
        last = send(t, phi)
    assert last.pose[0] == pytest.approx(1.0 + 0.49, abs=1e-6)
    cov_before = np.trace(last.covariance)

    # small step back: dropped as late (no answer), warned; the next good one is answered
    send(t - 300_000_000, phi - 1.5, answered=False)
    t += 20_000_000
    phi += 0.1
    after_late = send(t, phi)
    probe.wait_for(lambda: "[late_joint_state]" in proc.log_text(), 10.0, "late warning")
    assert after_late.pose[0] == pytest.approx(1.50, abs=1e-6)  # not disturbed

    # long pause: 120 s later, the wheels turned 600 rad (60 m) meanwhile
    t += 120_000_000_000
    phi += 600.0
    gap = send(t, phi, answered=True)
    # a wheel increment of 600 rad in 120 s (5 rad/s) is plausible: it is predicted, in
    # steps of max_predict_step_s; position follows the wheels, covariance grows
    assert np.all(np.isfinite(gap.pose)) and np.all(np.isfinite(gap.covariance))
    assert gap.pose[0] == pytest.approx(1.50 + 60.0, abs=1e-3)
    assert np.trace(gap.covariance) > cov_before
    eig = np.linalg.eigvalsh(gap.covariance)
    assert eig.min() >= -1e-12
    for _ in range(5):
        t += 20_000_000
        phi += 0.1
        cont = send(t, phi)
    assert cont.pose[0] == pytest.approx(61.50 + 0.05, abs=1e-3)

    # bag loop: stamps back to the start -> reset to the initial pose parameters
    t_loop, phi_loop = 10_020_000_000, 0.1
    first = send(t_loop, phi_loop)
    probe.wait_for(lambda: "[reset]" in proc.log_text(), 10.0, "reset warning")
    assert first.pose == pytest.approx([1.0, -3.0, 0.0], abs=1e-9)
    assert np.trace(first.covariance) < cov_before
    second = send(t_loop + 20_000_000, phi_loop + 0.1)
    assert second.pose[0] == pytest.approx(1.01, abs=1e-6)  # tracking again from there
    assert proc.alive
    log = proc.log_text()
    assert "time jumped back" in log and log.count("[reset]") == 1
    print(f"\ntime: 120 s gap predicted to x={gap.pose[0]:.3f} m (trace P {cov_before:.2e} -> "
          f"{np.trace(gap.covariance):.2e}); bag loop reset to the initial pose")
