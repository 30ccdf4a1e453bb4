"""Topic-level test harness: real node processes, real DDS, loopback only.

Design notes: ``docs/design.md`` (tests/ros_harness.py).
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import QoSProfile

from agv_msgs_py.node_runtime import make_executor
from agv_msgs_py.qos import qos_for_topic, with_depth
from agv_msgs_py.ros_run import loopback_environment, param_literal, resolve_executable

#: Subscription queue depth of the probe (a test recorder).
PROBE_DEPTH = 1000
#: Wall time a loaded 2-core machine may add before a node's callback runs (measured:
#: 10-15 ms beyond the exact bound in 1 of 8 runs). Timing bounds stated in sim time
#: add this × the real-time factor: the sim clock runs on while a process waits for a core.
SCHEDULING_SLACK_WALL_S = 0.04


def assert_covers(stamps_s: Any, t_from: float, t_to: float, max_gap_s: float,
                  what: str) -> None:
    """``stamps_s`` [s] cover [t_from, t_to] with no gap longer than ``max_gap_s``.

    How a test says "compared over the whole run": a probe on a loaded machine loses some
    messages of a reliable keep-last publisher (its history is shorter than a stall), so a
    count of a nominal rate measures the machine; a gap is what would hide a failure.
    """
    t = np.sort(np.asarray(stamps_s, dtype=float))
    assert t.size, f"no {what}"
    edges = np.concatenate([[t_from], t[(t >= t_from) & (t <= t_to)], [t_to]])
    gap = float(np.max(np.diff(edges)))
    assert gap <= max_gap_s, (f"{what}: a gap of {gap:.2f} s in [{t_from:.2f}, {t_to:.2f}] s "
                              f"(at most {max_gap_s} s)")


class NodeProcess:
    """One node process started as ``ros2 run <pkg> <exe>`` would start it."""

    def __init__(self, package: str, executable: str, *, domain_id: int, log_dir: Path,
                 params: Mapping[str, Any] | None = None,
                 params_file: str | os.PathLike[str] | None = None,
                 remaps: Mapping[str, str] | None = None, name: str | None = None,
                 extra_args: Sequence[str] = ()) -> None:
        self.package, self.executable = package, executable
        self.name = name or executable
        path = resolve_executable(package, executable)
        args = [path, *extra_args, "--ros-args"]
        if name:
            args += ["-r", f"__node:={name}"]
        if params_file:
            args += ["--params-file", str(params_file)]
        for k, v in (params or {}).items():
            args += ["-p", f"{k}:={param_literal(v)}"]
        for a, b in (remaps or {}).items():
            args += ["-r", f"{a}:={b}"]
        self.args = args
        self.log_path = Path(log_dir) / f"{self.name}.log"
        self._log = open(self.log_path, "w", encoding="utf-8")  # noqa: SIM115
        env = loopback_environment(domain_id=domain_id)
        env["RCUTILS_CONSOLE_OUTPUT_FORMAT"] = "[{severity}] [{name}]: {message}"
        self.proc = subprocess.Popen(args, stdout=self._log, stderr=subprocess.STDOUT, env=env,
                                     start_new_session=True)

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_text(self) -> str:
        if not self._log.closed:  # still readable after stop()
            self._log.flush()
        return self.log_path.read_text(encoding="utf-8", errors="replace")

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGINT, then SIGKILL after ``timeout_s``; returns the exit code."""
        if self.alive:
            try:
                self.proc.send_signal(signal.SIGINT)
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=timeout_s)
        self._log.close()
        return self.proc.returncode

    def kill(self) -> None:
        """SIGKILL right now (fault injection)."""
        if self.alive:
            self.proc.kill()
            self.proc.wait(timeout=5.0)


@dataclass
class Received:
    """A message with its receive time (test-process monotonic clock [s])."""

    t_recv: float
    msg: Any


@dataclass
class _Channel:
    msg_type: Any
    items: list[Received] = field(default_factory=list)


class TopicProbe:
    """Records messages on watched topics from a background-spinning test node."""

    def __init__(self, domain_id: int, name: str = "test_probe") -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node(name, context=self.context)
        self._executor = make_executor(context=self.context)  # the nodes' executor
        self._executor.add_node(self.node)
        self._cond = threading.Condition()
        self._channels: dict[str, _Channel] = {}
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._running = True
        self._thread.start()

    def _spin(self) -> None:
        while self._running and self.context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - shutting down
                if not self._running:
                    return
                raise

    def watch(self, topic: str, msg_type: Any, qos: QoSProfile | None = None) -> None:
        """Start recording ``topic``."""
        ch = _Channel(msg_type)
        self._channels[topic] = ch

        def cb(msg: Any, ch: _Channel = ch) -> None:
            with self._cond:
                ch.items.append(Received(time.monotonic(), msg))
                self._cond.notify_all()

        # A deep queue: a probe that stalls on a loaded machine must not lose messages
        # a reliable publisher still holds (depth does not affect QoS matching).
        self.node.create_subscription(msg_type, topic, cb,
                                      qos or with_depth(qos_for_topic(topic), PROBE_DEPTH))

    def messages(self, topic: str) -> list[Any]:
        with self._cond:
            return [r.msg for r in self._channels[topic].items]

    def received(self, topic: str) -> list[Received]:
        with self._cond:
            return list(self._channels[topic].items)

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Block until ``predicate()`` holds; fail the test with ``what`` after the deadline."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not predicate():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(f"timed out after {timeout_s:.1f} s waiting for {what}")
                self._cond.wait(timeout=min(remaining, 0.1))

    def wait_for_count(self, topic: str, n: int, timeout_s: float) -> list[Any]:
        """Wait until ``n`` messages arrived on ``topic``; return them."""
        self.wait_for(lambda: len(self._channels[topic].items) >= n, timeout_s,
                      f"{n} messages on {topic}")
        return self.messages(topic)

    def publisher(self, topic: str, msg_type: Any, qos: QoSProfile | None = None) -> Any:
        return self.node.create_publisher(msg_type, topic, qos or qos_for_topic(topic))

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=2.0)
        self._executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
