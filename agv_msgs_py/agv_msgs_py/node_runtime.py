"""What every node's ``main`` shares: --help, the Jazzy spin idiom, clean refusal.

``run_node`` prints the node's parameters for ``--help`` without touching DDS,
refuses to start with a one-line message naming a bad parameter (exit code 2), and
otherwise spins until Ctrl-C / SIGTERM / external shutdown.

While the node spins, SIGINT (Ctrl-C) and SIGTERM end it between two callbacks
(:class:`SpinInterruptGuard`): the spin loop returns, the node is destroyed, and only then
is the context shut down. rclpy's own handler would shut the context down at once, so a
callback already running (or queued in the EventsExecutor) would publish on an invalid
context; Python's default SIGINT handler would raise KeyboardInterrupt at whatever line a
callback is on (inside an MCAP write, a ``take_message``, a filter update), leaving that
object half-updated for the node's clean-up.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator, Sequence

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from agv_msgs_py.blas import limit_blas_threads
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


#: Environment variable choosing a node's executor: ``events`` (the default where rclpy has
#: it) or ``single`` (rclpy's SingleThreadedExecutor, the ``rclpy.spin`` one).
EXECUTOR_ENV = "AGV_RCLPY_EXECUTOR"
EXECUTORS = ("events", "single")
#: Longest wait of one ``spin_once`` [s]: how late a signal may end the spin.
SPIN_TIMEOUT_S = 0.1


def make_executor(kind: str | None = None, *, context: Context | None = None) -> Executor:
    """The executor a node spins in.

    ``events``: rclpy's EventsExecutor (``rclpy.experimental``, Jazzy 7.1+), which waits and
    dispatches in C++. Every wake-up of the SingleThreadedExecutor rebuilds its wait set in
    Python: a node on sim time woken by 100 Hz /clock spends 14.4 % of a core on it, 5.3 %
    with this one (``bench/executor_wakeups.py``). Where rclpy lacks it, ``single``.
    ``kind`` None: the ``AGV_RCLPY_EXECUTOR`` environment variable, else ``events``;
    ``context`` None: rclpy's default context.
    """
    kind = kind if kind is not None else os.environ.get(EXECUTOR_ENV, "events")
    if kind not in EXECUTORS:
        raise ValueError(f"{EXECUTOR_ENV}: {kind!r} is not one of {', '.join(EXECUTORS)}")
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:  # an rclpy older than Jazzy 7.1
            pass
        else:
            return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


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
    limit_blas_threads()  # one executor thread, small matrices (agv_msgs_py/blas.py)
    _GUARD.install()
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node: Node | None = None
    try:
        try:
            node = make_node()  # its ConfigBinding refuses unknown parameter names
        except ConfigError as exc:
            print(f"[{executable}] refusing to start: {exc}", file=sys.stderr)
            return EXIT_BAD_PARAMETER
        watchdog = SimClockWatchdog(node)  # noqa: F841 - kept alive by the node's timer
        executor = make_executor()
        executor.add_node(node)
        with _GUARD.spinning():
            # spin_once in a loop, not spin(): the EventsExecutor's spin() of rclpy 7.1.6
            # holds the GIL at 100 % CPU and never runs a callback, nor returns on shutdown
            while rclpy.ok() and not _GUARD.stop_requested:
                executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # An external shutdown (rclpy.shutdown from another thread) can invalidate the
        # context while the executor waits or a callback publishes; rclpy then raises
        # RCLError ("context is not valid") instead of ExternalShutdownException. That is a
        # shutdown, not a failure.
        if not _shutting_down(SHUTDOWN_GRACE_S):
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


class SpinInterruptGuard:
    """SIGINT and SIGTERM handlers that end the spin loop instead of interrupting it.

    Installed with rclpy's own signal handling off: while the executor spins, a signal only
    sets :attr:`stop_requested`; the loop of :func:`run_node` sees it within
    ``SPIN_TIMEOUT_S`` (or after the callback that is running) and returns, and the node is
    destroyed before the context is shut down. Outside the spin (start-up, clean-up) a
    signal raises KeyboardInterrupt at once.
    """

    def __init__(self) -> None:
        self._spinning = False
        self.stop_requested = False
        self.interrupts = 0  # signals received while spinning

    def install(self) -> None:
        """Make this the process's SIGINT and SIGTERM handler (main thread only)."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum: int, frame: object) -> None:
        if not self._spinning:
            raise KeyboardInterrupt
        self.stop_requested = True
        self.interrupts += 1

    @contextlib.contextmanager
    def spinning(self) -> Iterator[None]:
        """Context manager: the executor is spinning inside it (until a signal comes)."""
        self._spinning, self.stop_requested = True, False
        try:
            yield
        finally:
            self._spinning = False


_GUARD = SpinInterruptGuard()


def interrupts_received() -> int:
    """How many SIGINT / SIGTERM ended (or arrived during) this process's spin."""
    return _GUARD.interrupts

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
