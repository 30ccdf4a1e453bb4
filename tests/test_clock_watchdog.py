"""A node on sim time warns when /clock stops (time source gone) and when it resumes."""

from __future__ import annotations

import time

import pytest
from rosgraph_msgs.msg import Clock

from agv_msgs_py.conventions import TOPIC_CLOCK
from agv_msgs_py.conversions import ns_to_stamp
from agv_msgs_py.qos import CLOCK_QOS

pytestmark = pytest.mark.integration


def test_sim_time_node_warns_when_clock_stops_and_resumes(launch, probe) -> None:
    node = launch("agv_slam", "landmark_detector", params={"use_sim_time": True})
    clock_pub = probe.publisher(TOPIC_CLOCK, Clock, CLOCK_QOS)
    t_ns = 1_000_000_000

    def tick() -> None:
        nonlocal t_ns
        t_ns += 10_000_000
        clock_pub.publish(Clock(clock=ns_to_stamp(t_ns)))

    # Feed /clock until the node subscribes to it (graph), then a bit more.
    deadline = time.monotonic() + 20.0
    while probe.node.count_subscribers(TOPIC_CLOCK) == 0:
        assert node.alive, node.log_text()
        assert time.monotonic() < deadline, "the detector never subscribed to /clock"
        tick()
        time.sleep(0.01)
    for _ in range(50):
        tick()
        time.sleep(0.01)
    assert "[clock_stalled]" not in node.log_text()

    # Stop /clock: the warning must come within stall_s (2 s) + one check period (1 s).
    t_stop = time.monotonic()
    probe.wait_for(lambda: "sim time is no new /clock" in node.log_text(), 10.0,
                   "the [clock_stalled] warning")
    assert time.monotonic() - t_stop <= 4.0
    assert node.alive

    # Resume: the node says so and keeps running.
    deadline = time.monotonic() + 10.0
    while "/clock resumed" not in node.log_text():
        assert time.monotonic() < deadline, node.log_text()
        tick()
        time.sleep(0.02)
    assert node.log_text().count("sim time is no new /clock") == 1
