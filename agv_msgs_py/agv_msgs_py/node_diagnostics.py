"""A node's ``/diagnostics`` publisher: input monitors fed by callbacks, a steady-clock timer.

The figures come from :mod:`agv_msgs_py.diagnostics` (pure); this module only stamps,
converts and publishes. The timer runs on the steady clock, so a node on sim time whose
clock stopped (simulator gone) still reports its dead inputs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from agv_msgs_py.cdr import CdrHeader
from agv_msgs_py.conventions import TOPIC_DIAGNOSTICS, node_topic
from agv_msgs_py.conversions import make_diagnostic_array, stamp_to_ns
from agv_msgs_py.diagnostics import (
    DiagnosticsConfig,
    DiagnosticsReporter,
    InputMonitor,
    TaskStatus,
    hardware_id_for,
)
from agv_msgs_py.qos import qos_for_topic


class NodeDiagnostics:
    """``/diagnostics`` of one node: ``monitor()`` inputs, ``extra`` adds the node's tasks."""

    def __init__(self, node: Node, config: DiagnosticsConfig,
                 extra: Callable[[float], list[TaskStatus]] | None = None) -> None:
        self._node = node
        self.config = config
        self._extra = extra
        self._name = node.get_name()
        self.hardware_id = hardware_id_for(node.get_namespace(), config.hardware_id)
        self.monitors: list[InputMonitor] = []
        self._reporter = DiagnosticsReporter(config)
        self._pub = node.create_publisher(DiagnosticArray, node_topic(TOPIC_DIAGNOSTICS),
                                          qos_for_topic(TOPIC_DIAGNOSTICS))
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = node.create_timer(config.check_period_s, self._on_timer,
                                        clock=self._steady)

    def monitor(self, topic: str, *, required: bool = True,
                expected_rate_hz: float | None = None) -> InputMonitor:
        """A monitor for an input topic (its resolved name is what the status shows)."""
        m = InputMonitor(topic, self.config, time.monotonic(), required=required,
                         expected_rate_hz=expected_rate_hz)
        self.monitors.append(m)
        return m

    def received(self, monitor: InputMonitor, stamp: Time | CdrHeader | None = None) -> float:
        """Count a message; returns its latency, the node's clock minus ``stamp`` [s] (a
        header stamp, or a header read from CDR; nan without a stamp)."""
        latency = math.nan
        if stamp is not None:
            stamp_ns = stamp_to_ns(stamp)
            if stamp_ns:
                latency = (self._node.get_clock().now().nanoseconds - stamp_ns) * 1e-9
        monitor.on_message(time.monotonic(), latency)
        return latency

    def unreadable(self, monitor: InputMonitor) -> None:
        """Count a message of ``monitor``'s input that could not be read: received, dropped."""
        self.received(monitor)
        monitor.dropped += 1

    def statuses(self, now_s: float | None = None) -> list[TaskStatus]:
        now_s = time.monotonic() if now_s is None else now_s
        out = [m.status(self._name, now_s) for m in self.monitors]
        if self._extra is not None:
            out += self._extra(now_s)
        return out

    def _on_timer(self) -> None:
        now_s = time.monotonic()
        statuses = self.statuses(now_s)
        if self._reporter.due(now_s, statuses):
            self._pub.publish(make_diagnostic_array(
                self._node.get_clock().now().nanoseconds, statuses, self.hardware_id))
