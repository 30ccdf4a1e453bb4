"""What every node's ``main`` shares: --help, the Jazzy spin idiom, clean refusal.

``run_node`` prints the node's parameters for ``--help`` without touching DDS,
refuses to start with a one-line message naming a bad parameter (exit code 2), and
otherwise spins until Ctrl-C / SIGTERM / external shutdown.

While the node spins, Ctrl-C ends it the way SIGTERM does: rclpy's signal handler shuts the
context down and the executor returns. Python's own SIGINT handler would also raise
KeyboardInterrupt at whatever line a callback is on (inside an MCAP write, a ``take_message``,
a filter update), leaving that object half-updated for the node's clean-up
(:class:`SpinInterruptGuard`).
"""

from __future__ import annotations

import contextlib
import signal
import sys
import time
from collections.abc import Callable, Iterator, Sequence

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from agv_msgs_py.config import ConfigError, parameter_fields
from agv_msgs_py.param_overrides import register_process_arguments

EXIT_BAD_PARAMETER = 2


def parameter_help(configs: Sequence[type], prefix: str = "") -> str:
    """A table of the parameters a node declares, from its config dataclasses."""
    lines = []
    for cls in configs:
        for name, t, f in parameter_fields(cls, prefix):
            meta = f.metadata
            tname = getattr(t, "__name__", str(t))
            rng = ""
            if meta.get("min") is not None or meta.get("max") is not None:
                rng = f" range [{meta.get('min')}, {meta.get('max')}]"
            if meta.get("choices"):
                rng += f" choices {list(meta['choices'])}"
            ro = " (read-only)" if meta.get("read_only") else ""
            lines.append(f"  {name} ({tname}, default {f.default!r}){rng}{ro}\n"
                         f"      {meta['description']}")
    return "\n".join(lines)


def wants_help(argv: Sequence[str]) -> bool:
    """True for ``-h``/``--help`` before any ``--ros-args``."""
    args = list(argv[1:])
    if "--ros-args" in args:
        args = args[: args.index("--ros-args")]
    return "-h" in args or "--help" in args


def run_node(make_node: Callable[[], Node], *, executable: str, description: str,
             configs: Sequence[type] = (), usage_extra: str = "",
             argv: Sequence[str] | None = None) -> int:
    """Run a node with the Jazzy idiom; returns the process exit code."""
    argv = list(sys.argv if argv is None else argv)
    if wants_help(argv):
        print(f"usage: {executable} [--ros-args -p name:=value | --params-file FILE | -r from:=to]\n")
        print(description.strip() + "\n")
        if usage_extra:
            print(usage_extra.strip() + "\n")
        if configs:
            print("parameters:")
            print(parameter_help(configs))
        return 0
    register_process_arguments(argv)
    _GUARD.install()  # before rclpy.init: rclpy's handler chains to this one
    rclpy.init(args=argv)
    node: Node | None = None
    try:
        try:
            node = make_node()  # its ConfigBinding refuses unknown parameter names
        except ConfigError as exc:
            print(f"[{executable}] refusing to start: {exc}", file=sys.stderr)
            return EXIT_BAD_PARAMETER
        watchdog = SimClockWatchdog(node)  # noqa: F841 - kept alive by the node's timer
        with _GUARD.spinning():
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # A SIGINT/SIGTERM can invalidate the context while the executor builds its
        # wait set; rclpy then raises RCLError ("context is not valid") instead of
        # ExternalShutdownException. Or the KeyboardInterrupt of the signal lands inside a
        # take_message and pybind11 turns it into RuntimeError ("Unable to convert call
        # argument '0' to Python object", seen under load) a moment before rclpy's signal
        # thread shuts the context down. Both are a shutdown, not a failure.
        if not _shutting_down(SHUTDOWN_GRACE_S):
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


class SpinInterruptGuard:
    """A SIGINT handler that raises KeyboardInterrupt only when no executor is spinning.

    rclpy (Jazzy) handles SIGINT itself, shutting the contexts down, and then calls the
    handler that was installed before ``rclpy.init``. Python's default one raises
    KeyboardInterrupt at an arbitrary bytecode of the main thread: a recorder stopped with
    Ctrl-C while a message was being added to its MCAP chunk closed the file with a record
    longer than its chunk (a corrupt bag; seen in a ``make test`` run). Installed before
    ``rclpy.init``, this handler lets rclpy's shutdown end the spin; outside the spin
    (start-up, clean-up) Ctrl-C still interrupts at once.
    """

    def __init__(self) -> None:
        self._spinning = False
        self.interrupts = 0  # SIGINTs received while spinning

    def install(self) -> None:
        """Make this the process's Python SIGINT handler (main thread only)."""
        signal.signal(signal.SIGINT, self._handle)

    def _handle(self, signum: int, frame: object) -> None:
        if not self._spinning:
            raise KeyboardInterrupt
        self.interrupts += 1

    @contextlib.contextmanager
    def spinning(self) -> Iterator[None]:
        """Context manager: the executor is spinning inside it."""
        self._spinning = True
        try:
            yield
        finally:
            self._spinning = False


_GUARD = SpinInterruptGuard()

#: How long a node that raised waits to see whether a shutdown caused it [s].
SHUTDOWN_GRACE_S = 0.5


def _shutting_down(grace_s: float) -> bool:
    """True when the default context is, or within ``grace_s`` becomes, shut down."""
    deadline = time.monotonic() + grace_s
    while rclpy.ok():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


class ThrottledWarner:
    """Warn once per cause, then at most every ``period_s`` per cause (wall clock).

    rclpy's ``throttle_duration_sec`` throttles per call site; a node that can fail
    for many reasons wants one line per cause instead.
    """

    def __init__(self, node: Node, period_s: float = 5.0) -> None:
        self._node = node
        self._period_s = period_s
        self._last: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def warn(self, cause: str, message: str) -> None:
        """Log ``message`` under ``cause`` unless that cause was logged recently."""
        self.counts[cause] = self.counts.get(cause, 0) + 1
        now = time.monotonic()
        last = self._last.get(cause)
        if last is None or now - last >= self._period_s:
            n = self.counts[cause]
            suffix = f" (x{n} so far)" if n > 1 else ""
            self._node.get_logger().warning(f"[{cause}] {message}{suffix}")
            self._last[cause] = now


class SimClockWatchdog:
    """Warn when a node on sim time stops receiving /clock (simulator or player gone).

    A node with ``use_sim_time`` whose time source dies is alive but frozen: its ROS
    timers stop and nothing it would log about stale data ever fires. This watchdog
    runs on the steady (wall) clock, checks every ``stall_s / 2`` whether the node's
    ROS time advanced, warns once per stall (then every ``stall_s * 5``) and logs when
    time resumes. Before the first /clock it waits ``start_grace_s``: the nodes of a stack
    start together, and one that is up before agv_sim (or play) publishes its first /clock
    is waiting for it, not stalled. It does nothing for nodes on the system clock.
    """

    def __init__(self, node: Node, stall_s: float = 2.0, start_grace_s: float = 10.0) -> None:
        self._node = node
        self._stall_s = stall_s
        self._start_grace_s = start_grace_s
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._last_ros_ns: int | None = None
        self._last_change_s = time.monotonic()
        self._stalled = False
        self._last_warn_s = 0.0
        self.stalls = 0
        self._timer = node.create_timer(stall_s / 2.0, self._check, clock=self._steady)

    def _uses_sim_time(self) -> bool:
        try:
            return bool(self._node.get_parameter("use_sim_time").value)
        except Exception:  # noqa: BLE001 - parameter not declared: not on sim time
            return False

    def _check(self) -> None:
        if not self._uses_sim_time():
            return
        now_s = time.monotonic()
        ros_ns = self._node.get_clock().now().nanoseconds
        if ros_ns != self._last_ros_ns:
            if self._stalled:
                self._node.get_logger().info(
                    f"[clock_stalled] /clock resumed after {now_s - self._last_change_s:.1f} s")
            self._last_ros_ns, self._last_change_s, self._stalled = ros_ns, now_s, False
            return
        idle = now_s - self._last_change_s
        if idle < (self._stall_s if ros_ns else max(self._stall_s, self._start_grace_s)):
            return
        if not self._stalled or now_s - self._last_warn_s >= 5.0 * self._stall_s:
            if not self._stalled:
                self.stalls += 1
            what = "never received" if not ros_ns else f"no new /clock for {idle:.1f} s"
            self._node.get_logger().warning(
                f"[clock_stalled] use_sim_time is true but sim time is {what}: is the "
                "simulator (agv_sim) or the bag player (play) running?")
            self._stalled, self._last_warn_s = True, now_s
