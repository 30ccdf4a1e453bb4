"""``record``: raw subscriptions written to a rosbag2-compatible MCAP file.

Design notes: ``docs/design.md`` (record_node.py).
"""

from __future__ import annotations

import datetime as _dt
import functools
import os
import sys
import time
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from agv_hw_sim.record_core import (
    RECORD_QUEUE_DEPTH,
    RecordConfig,
    log_time_custom_data,
    output_path,
    topics_to_record,
)
from agv_msgs_py.mcap_io import McapError, McapWriter, message_class, qos_profiles_yaml
from agv_msgs_py.node_runtime import ThrottledWarner, run_node
from agv_msgs_py.parameters import ConfigBinding
from agv_msgs_py.qos import qos_for_topic


def subscription_qos(topic: str, offered: list[QoSProfile]) -> QoSProfile:
    """The recorder's QoS for ``topic`` given the publishers' offered profiles."""
    base = qos_for_topic(topic)
    reliability = base.reliability
    if any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in offered):
        reliability = ReliabilityPolicy.BEST_EFFORT
    durability = DurabilityPolicy.VOLATILE
    if offered and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered):
        durability = DurabilityPolicy.TRANSIENT_LOCAL
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(base.depth, RECORD_QUEUE_DEPTH),
                      reliability=reliability, durability=durability)


class RecordNode(Node):
    """Records topics to one MCAP file until shut down."""

    def __init__(self) -> None:
        super().__init__("record")
        self._binding = ConfigBinding(self, RecordConfig)
        cfg = self._binding.config
        self.cfg = cfg
        self._warn = ThrottledWarner(self)
        self.path = output_path(cfg.output, _dt.datetime.now())
        parent = os.path.dirname(self.path)
        if parent:
            os.makedirs(parent, exist_ok=True)
        sim_time = bool(self.get_parameter("use_sim_time").value)
        # On sim time nothing is subscribed before the first /clock: a message received
        # earlier would be logged at time 0, out of time (rosbag2 record --use-sim-time
        # waits for /clock the same way).
        self._await_clock = sim_time
        self._writer: McapWriter | None = McapWriter(
            self.path, chunk_size=cfg.chunk_size_bytes, compression=cfg.compression,
            custom_data=log_time_custom_data(sim_time))
        self._wanted = tuple(self.resolve_topic_name(t) for t in cfg.topics)
        self._subs: dict[str, Any] = {}
        self._skipped: set[str] = set()
        self._counts: dict[str, int] = {}
        self._last_flush = time.monotonic()
        self._discover()
        # Graph polling and flushing are wall-clock chores: a steady-clock timer keeps them
        # running with use_sim_time:=true before /clock starts and after it stops.
        self._timer = self.create_timer(cfg.discovery_period_s, self._on_timer,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        what = ", ".join(self._wanted) if self._wanted else "every discovered topic"
        waiting = " once /clock starts" if self._await_clock else ""
        self.get_logger().info(f"recording {what} to {self.path}{waiting}")

    # --- discovery -------------------------------------------------------------
    def _on_timer(self) -> None:
        self._discover()
        self._maybe_flush()

    def _discover(self) -> None:
        if self._writer is None or not self._clock_started():
            return
        graph = self.get_topic_names_and_types()
        new = topics_to_record(graph, self._wanted, self.cfg.exclude_topics,
                               set(self._subs) | self._skipped)
        for topic, type_name in new:
            self._subscribe(topic, type_name)

    def _clock_started(self) -> bool:
        """False on sim time until this node's clock has received a /clock (it reads 0)."""
        if self._await_clock:
            if self.get_clock().now().nanoseconds == 0:
                return False
            self._await_clock = False
            self.get_logger().info("first /clock received: subscribing")
        return True

    def _subscribe(self, topic: str, type_name: str) -> None:
        assert self._writer is not None
        try:
            cls = message_class(type_name)
        except McapError as exc:
            self._skipped.add(topic)
            self._warn.warn("unknown_type", f"not recording {topic}: {exc}")
            return
        offered = [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]
        if not offered:
            # Known only from a subscriber so far (or its publisher's endpoint is not
            # discovered yet): nothing to record, and the durability to ask for is unknown
            # (volatile would miss a latched message). The next discovery tick retries.
            return
        qos = subscription_qos(topic, offered)
        try:
            self._writer.add_topic(topic, type_name,
                                   qos_profiles_yaml(offered))
        except McapError as exc:
            self._skipped.add(topic)
            self._warn.warn("add_topic", f"not recording {topic}: {exc}")
            return
        self._counts[topic] = 0
        self._subs[topic] = self.create_subscription(
            cls, topic, functools.partial(self._on_message, topic), qos, raw=True)
        self.get_logger().info(
            f"recording {topic} [{type_name}] ({qos.reliability.name.lower()}, "
            f"{qos.durability.name.lower()})")

    # --- data ------------------------------------------------------------------
    def _on_message(self, topic: str, data: bytes) -> None:
        if self._writer is None:
            return
        log_time_ns = self.get_clock().now().nanoseconds
        try:
            self._writer.write_serialized(topic, data, log_time_ns)
        except (OSError, McapError) as exc:
            self._warn.warn("write", f"cannot write a message on {topic}: {exc}")
            return
        self._counts[topic] += 1
        if self._counts[topic] == 1:
            self.get_logger().info(f"first message on {topic}")
        self._maybe_flush()

    def _maybe_flush(self) -> None:
        if self._writer is None or self.cfg.flush_period_s <= 0.0:
            return
        now = time.monotonic()
        if now - self._last_flush >= self.cfg.flush_period_s:
            self._last_flush = now
            try:
                self._writer.flush()
            except OSError as exc:
                self._warn.warn("write", f"cannot flush {self.path}: {exc}")

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        return dict(self._counts)

    def close(self) -> None:
        """Finish the MCAP file (idempotent)."""
        writer, self._writer = self._writer, None
        if writer is None:
            return
        try:
            writer.close()
        except OSError as exc:
            print(f"[record] could not finish {self.path}: {exc}", file=sys.stderr)
            return
        total = sum(self._counts.values())
        line = (f"[record] closed {self.path}: {total} messages on {len(self._counts)} topics "
                f"({os.path.getsize(self.path)} bytes)")
        # After SIGINT the context is shut down; rcutils logging may be gone: print.
        print(line, file=sys.stderr, flush=True)

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``ros2 run agv_hw_sim record``."""
    try:
        rc = run_node(
            RecordNode, executable="record", configs=[RecordConfig], argv=argv,
            description="Record topics (raw CDR) to a rosbag2-compatible MCAP file; "
                        "SIGINT/SIGTERM finish the file.",
            usage_extra="example: record --ros-args -p output:=out/run.mcap "
                        "-p topics:=[/scan,/joint_states]\n"
                        "inspect: python -m agv_msgs_py.mcap_io summary out/run.mcap")
    except McapError as exc:
        print(f"[record] error: {exc}", file=sys.stderr)
        rc = 1
    sys.exit(rc)
