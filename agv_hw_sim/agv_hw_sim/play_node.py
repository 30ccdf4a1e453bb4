"""``play``: publish a bag's raw messages with their recorded timing.

Design notes: ``docs/design.md`` (play_node.py).
"""

from __future__ import annotations

import sys
import threading
import time
import warnings
from typing import Any

from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from agv_hw_sim.play_core import PlayConfig, playback_events
from agv_msgs_py.config import ConfigError
from agv_msgs_py.conventions import TOPIC_CLOCK
from agv_msgs_py.conversions import ns_to_stamp
from agv_msgs_py.mcap_io import (
    BagMessage,
    McapError,
    McapTruncatedWarning,
    bag_summary,
    message_class,
    read_messages,
)
from agv_msgs_py.node_runtime import run_node
from agv_msgs_py.parameters import ConfigBinding
from agv_msgs_py.qos import CLOCK_QOS, qos_for_topic, with_depth

#: At the end: wait this long at most for reliable subscribers to acknowledge [s] ...
#: Publisher queue depth (replaying at ``rate`` 4 is a 200 Hz joint-state burst).
PLAY_QUEUE_DEPTH = 100
DRAIN_TIMEOUT_S = 5.0
#: ... and this long for best-effort ones to read the last samples [s].
DRAIN_LINGER_S = 0.3


class PlayNode(Node):
    """Plays one MCAP bag, then shuts its context down (unless looping)."""

    def __init__(self) -> None:
        super().__init__("play")
        self._binding = ConfigBinding(self, PlayConfig)
        cfg = self.cfg = self._binding.config
        if self.get_parameter("use_sim_time").value:
            raise ConfigError("use_sim_time", "play is the time source (/clock) and must run "
                              "on wall time; set it on the other nodes")
        summary = bag_summary(cfg.input)  # McapError: missing / empty / garbage file
        if summary["truncated"]:
            self.get_logger().warning(summary["warning"] + "; playing the readable part")
        # The warning was reported once above; the playback passes re-read the file.
        warnings.filterwarnings("ignore", category=McapTruncatedWarning)
        in_bag = summary["types"]
        counts = summary["counts"]
        selected = [t for t in (cfg.topics or summary["topics"]) if counts.get(t, 0) > 0]
        missing = [t for t in cfg.topics if t not in in_bag]
        if missing:
            self.get_logger().warning(f"not in the bag, not played: {', '.join(missing)}")
        if cfg.publish_clock and TOPIC_CLOCK in selected:
            selected.remove(TOPIC_CLOCK)
            self.get_logger().info("publish_clock is set: the bag's own /clock is not replayed")
        n_msgs = sum(counts[t] for t in selected)
        if n_msgs == 0:
            raise McapError(f"{cfg.input}: no messages to play on "
                            f"{', '.join(cfg.topics or summary['topics']) or 'any topic'}")
        self.topics = selected
        self._pubs: dict[str, Any] = {
            t: self.create_publisher(message_class(in_bag[t]), t,
                                     with_depth(qos_for_topic(t), PLAY_QUEUE_DEPTH))
            for t in selected
        }
        self._clock_pub = (self.create_publisher(Clock, TOPIC_CLOCK, CLOCK_QOS)
                           if cfg.publish_clock else None)
        self.error: str | None = None
        self.played = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="playback", daemon=True)
        self.get_logger().info(
            f"playing {n_msgs} messages on {len(selected)} topics of {cfg.input} "
            f"({summary['duration_s']:.2f} s) at rate {cfg.rate}"
            f"{', looping' if cfg.loop else ''}{', publishing /clock' if cfg.publish_clock else ''}")
        self._thread.start()

    # --- playback thread -------------------------------------------------------
    def _run(self) -> None:
        try:
            if self.cfg.wait_for_subscribers:
                while not self._stop.is_set() and any(
                        p.get_subscription_count() == 0 for p in self._pubs.values()):
                    self._stop.wait(0.05)
            if self._stop.wait(self.cfg.start_delay_s):
                return
            passes = 0
            t_start = time.monotonic()
            while not self._stop.is_set():
                self._play_once()
                passes += 1
                if not self.cfg.loop:
                    break
            if not self._stop.is_set():
                self._drain()
                self.get_logger().info(f"done: {self.played} messages in {passes} pass(es), "
                                       f"{time.monotonic() - t_start:.2f} s")
        except McapError as exc:
            self.error = str(exc)
        except Exception as exc:  # noqa: BLE001 - shutting down races end here too
            if not self._stop.is_set() and self.context.ok():
                self.error = f"playback failed: {exc!r}"
        finally:
            if not self._stop.is_set():
                self.context.try_shutdown()

    def _drain(self) -> None:
        """Before exiting: let subscribers acknowledge (reliable) or read (best effort) the tail.

        Destroying a publisher drops reliable samples not yet acknowledged, and the
        shared-memory segment of best-effort ones not yet read, so an immediate exit
        would lose the last messages of the bag.
        """
        for pub in self._pubs.values():
            if not pub.wait_for_all_acked(Duration(seconds=DRAIN_TIMEOUT_S)):
                self.get_logger().warning(f"{pub.topic_name}: not every subscriber acknowledged "
                                          f"the last messages within {DRAIN_TIMEOUT_S} s")
        self._stop.wait(DRAIN_LINGER_S)

    def _play_once(self) -> None:
        messages = read_messages(self.cfg.input, self.topics)
        clock_hz = self.cfg.clock_rate_hz if self._clock_pub is not None else None
        t0 = time.monotonic_ns()
        duration_ns = (round(self.cfg.playback_duration_s * 1e9)
                       if self.cfg.playback_duration_s > 0 else None)
        events = playback_events(((m.log_time_ns, m) for m in messages), rate=self.cfg.rate,
                                 clock_rate_hz=clock_hz, duration_ns=duration_ns)
        for ev in events:
            delay_ns = t0 + ev.wall_offset_ns - time.monotonic_ns()
            if delay_ns > 0 and self._stop.wait(delay_ns * 1e-9):
                return
            if self._stop.is_set():
                return
            if ev.item is None:
                assert self._clock_pub is not None
                self._clock_pub.publish(Clock(clock=ns_to_stamp(ev.bag_time_ns)))
            else:
                self._publish(ev.item)

    def _publish(self, m: BagMessage) -> None:
        self._pubs[m.topic].publish(m.data)  # bytes → publish_raw: byte-identical
        self.played += 1

    def destroy_node(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        super().destroy_node()


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``ros2 run agv_hw_sim play``."""
    nodes: list[PlayNode] = []

    def make() -> PlayNode:
        node = PlayNode()
        nodes.append(node)
        return node

    try:
        rc = run_node(
            make, executable="play", configs=[PlayConfig], argv=argv,
            description="Play an MCAP bag: raw messages with their recorded timing (scaled by "
                        "rate), /clock from the bag's time; exits 0 when done, 1 on a bad file.",
            usage_extra="example: play --ros-args -p input:=out/run.mcap -p rate:=2.0")
    except McapError as exc:
        print(f"[play] error: {exc}", file=sys.stderr)
        sys.exit(1)
    if nodes and nodes[0].error:
        print(f"[play] error: {nodes[0].error}", file=sys.stderr)
        rc = 1
    sys.exit(rc)
