"""A small stack supervisor: ``ros2 launch`` without the launch system.

Starts each node as its own process, exactly as ``ros2 run <pkg> <exe>`` would
(``agv_msgs_py.ros_run.resolve_executable``), with one parameters YAML for the
whole stack::

    <exe> --ros-args -r __node:=<name> --params-file <stack.yaml> [-p <name>:k:=v ...] [-r a:=b ...]

With a ``namespace`` (``--namespace /agv1``) every node also gets ``-r __ns:=/agv1`` (its
relative topics move there) and, since rcl matches a bare section or ``-p`` scope only in
the root namespace, one rewritten params file instead (as Nav2's RewrittenYaml): each node
section becomes ``/**/<name>`` with the overrides merged in, ``/**`` gets the shared ones
(``robot.frame_prefix``). /clock is global and has one source: the first stack's simulator;
a further stack gets ``follow_clock`` (its agv_sim on sim time without publishing /clock,
stepping with the received one). Details: ``docs/operations.md``.

in dependency order. After each start it waits — on the ROS graph, never on a
sleep — until the node is visible and its declared topics have publishers. While
the stack runs, a child that exits is an error naming it; a topic that never
shows up before its deadline is an error naming it. Ctrl-C (SIGINT) or SIGTERM
to the supervisor is forwarded: children get SIGINT in reverse start order, then
SIGTERM and SIGKILL after a grace period. Each node logs to ``<log_dir>/<name>.log``.

Importable (``Supervisor``, ``NodeSpec``, ``GraphProbe``) and a CLI::

    python bringup/supervisor.py [--params-file bringup/stack.yaml] [--out out/stack]
        [--domain-id N] [--only NODE ...] [--duration S]
        [--namespace /agv1 [--frame-prefix agv1/] [--follow-clock]]

The CLI brings up the default stack and runs until Ctrl-C (or ``--duration``).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agv_msgs_py.config import ANY_NAMESPACE, WILDCARD_SECTIONS, flatten_parameters
from agv_msgs_py.conventions import node_topic, resolve_topic
from agv_msgs_py.ros_run import param_literal

BRINGUP_DIR = Path(__file__).resolve().parent
DEFAULT_PARAMS_FILE = BRINGUP_DIR / "stack.yaml"
#: Key of a stack YAML's ``/**`` section (parameters of every node) in :func:`load_stack_sections`.
WILDCARD = "/**"

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_INTERRUPTED = 130


class StackError(RuntimeError):
    """The stack failed; the message names the node or topic at fault."""


class NodeDied(StackError):
    """A node process exited while the stack was supposed to run."""

    def __init__(self, name: str, returncode: int, log_tail: str) -> None:
        tail = ("\n    " + log_tail.replace("\n", "\n    ")) if log_tail else ""
        super().__init__(f"node '{name}' died (exit code {returncode}); last log lines:{tail}")
        self.node = name
        self.returncode = returncode


class TopicTimeout(StackError):
    """Something expected on the ROS graph (node, publisher, data) never appeared."""

    def __init__(self, what: str, timeout_s: float, missing: Sequence[str]) -> None:
        super().__init__(f"{what}: never appeared within {timeout_s:.0f} s: {', '.join(missing)}")
        self.missing = list(missing)




@dataclass(frozen=True)
class NodeSpec:
    """One node of the stack.

    ``name`` is the node name (and its section in the stack YAML); ``publishes``
    lists topics that must have a publisher before the next node starts.
    ``command`` replaces the ament executable (stand-ins in tests).
    """

    name: str
    package: str
    executable: str
    publishes: tuple[str, ...] = ()
    params: Mapping[str, Any] = field(default_factory=dict)
    remaps: Mapping[str, str] = field(default_factory=dict)
    command: tuple[str, ...] | None = None
    ros_node: bool = True  # False: a plain process, not expected on the ROS graph


def default_stack() -> list[NodeSpec]:
    """The AGV stack in dependency order: recorder first so nothing is missed."""
    return [
        NodeSpec("record", "agv_hw_sim", "record"),
        NodeSpec("agv_sim", "agv_hw_sim", "agv_sim",
                 publishes=("/clock", "/scan", "/joint_states", "/ground_truth")),
        NodeSpec("robot_state", "agv_hw_sim", "robot_state", publishes=("/robot_description",)),
        NodeSpec("landmark_detector", "agv_slam", "landmark_detector", publishes=("/landmarks",)),
        NodeSpec("ekf_slam", "agv_slam", "ekf_slam", publishes=("/slam/odom",)),
        NodeSpec("backstepping_tracker", "agv_control", "backstepping_tracker",
                 publishes=("/cmd_vel", "/reference_pose")),
    ]


def clock_follower(spec: NodeSpec) -> NodeSpec:
    """``spec`` for a stack that follows the graph's /clock: its agv_sim on sim time,
    publishing no /clock (the other nodes are on sim time already)."""
    params: dict[str, Any] = dict(spec.params)
    publishes = spec.publishes
    if spec.executable == "agv_sim":
        params.update(use_sim_time=True, publish_clock=False)
        publishes = tuple(t for t in publishes if t != "/clock")
    return NodeSpec(spec.name, spec.package, spec.executable, publishes, params, spec.remaps,
                    spec.command, spec.ros_node)


def load_stack(path: str | Path) -> dict[str, dict[str, Any]]:
    """``{node: parameters}`` of a stack YAML, as each node receives them (dotted names).

    The ``/**`` section (every node) is merged under each node's own section, the node's
    own values winning, as rcl applies it; the wildcard is not a node of its own (see
    :func:`load_stack_sections`).
    """
    sections = load_stack_sections(path)
    wildcard = sections.pop(WILDCARD, {})
    return {node: {**wildcard, **params} for node, params in sections.items()}


def load_stack_sections(path: str | Path) -> dict[str, dict[str, Any]]:
    """``{section: parameters}`` of a stack YAML as written (``/**`` under :data:`WILDCARD`,
    ``/**/ekf_slam`` and ``ekf_slam`` both under ``ekf_slam``)."""
    import yaml

    with open(path, encoding="utf-8") as fh:
        doc = yaml.safe_load(fh) or {}
    if not isinstance(doc, dict):
        raise TypeError(f"{path}: not a ROS parameters YAML mapping")
    out: dict[str, dict[str, Any]] = {}
    for k, v in doc.items():
        if not isinstance(v, dict):
            continue
        key = str(k)
        name = (WILDCARD if key in WILDCARD_SECTIONS
                else key.removeprefix(ANY_NAMESPACE).lstrip("/"))
        out.setdefault(name, {}).update(flatten_parameters(v.get("ros__parameters") or {}))
    return out


def message_class_from_name(type_name: str) -> type:
    """``pkg/msg/Type`` → the rclpy message class."""
    pkg, _, cls = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), cls)  # type: ignore[no-any-return]


@dataclass
class TopicRecord:
    """What the probe saw on one topic (monotonic receive time [s])."""

    count: int = 0
    last: Any = None
    last_recv_s: float = float("nan")


class GraphProbe:
    """An rclpy node in the supervisor process: looks at the graph, counts data."""

    def __init__(self, domain_id: int, name: str = "bringup_probe") -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions

        self._rclpy = rclpy
        self.context = Context()
        # The supervisor handles SIGINT itself (forwarding it to the children).
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(name, context=self.context)
        # Best effort + volatile matches every publisher, reliable or not.
        self._qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._lock = threading.Lock()
        self._records: dict[str, TopicRecord] = {}
        self._callbacks: dict[str, list[Callable[[Any], None]]] = {}
        self._pending: set[str] = set()
        self._subscribed: set[str] = set()
        self._running = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self._running and self.context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except Exception:  # shutting down
                if not self._running:
                    return
                raise

    # --- graph ----------------------------------------------------------------------
    def node_names(self) -> set[str]:
        """Names of the nodes currently on the graph."""
        return set(self.node.get_node_names())

    def node_fqns(self) -> set[str]:
        """Fully qualified names (``/agv1/ekf_slam``) of the nodes on the graph."""
        return {(ns.rstrip("/") + "/" + n) for n, ns in
                self.node.get_node_names_and_namespaces()}

    def has_publisher(self, topic: str) -> bool:
        """True once ``topic`` has at least one publisher."""
        return self.node.count_publishers(topic) > 0

    def topic_type(self, topic: str) -> str | None:
        """The type name of ``topic`` on the graph, if any publisher or subscriber has it."""
        for name, types in self.node.get_topic_names_and_types():
            if name == topic and types:
                return str(types[0])
        return None

    # --- data -----------------------------------------------------------------------
    def watch(self, topic: str, msg_type: type | None = None,
              callback: Callable[[Any], None] | None = None) -> None:
        """Count messages on ``topic``; without ``msg_type`` it is taken from the graph."""
        with self._lock:
            self._records.setdefault(topic, TopicRecord())
            if callback is not None:
                self._callbacks.setdefault(topic, []).append(callback)
            if topic in self._pending or topic in self._subscribed:
                return
        if msg_type is None:
            with self._lock:
                self._pending.add(topic)
            self.poll()
        else:
            self._subscribe(topic, msg_type)

    def _subscribe(self, topic: str, msg_type: type) -> None:
        with self._lock:
            self._subscribed.add(topic)

        def cb(msg: Any) -> None:
            with self._lock:
                rec = self._records[topic]
                rec.count += 1
                rec.last = msg
                rec.last_recv_s = time.monotonic()
                cbs = list(self._callbacks.get(topic, ()))
            for c in cbs:
                c(msg)

        self.node.create_subscription(msg_type, topic, cb, self._qos)

    def poll(self) -> None:
        """Subscribe to watched topics whose type has appeared on the graph."""
        with self._lock:
            pending = list(self._pending)
        for topic in pending:
            type_name = self.topic_type(topic)
            if type_name is not None:
                with self._lock:
                    self._pending.discard(topic)
                self._subscribe(topic, message_class_from_name(type_name))

    def count(self, topic: str) -> int:
        """Messages received on ``topic`` so far."""
        with self._lock:
            rec = self._records.get(topic)
            return 0 if rec is None else rec.count

    def last(self, topic: str) -> Any:
        """The last message on ``topic`` (None before the first)."""
        with self._lock:
            rec = self._records.get(topic)
            return None if rec is None else rec.last

    def close(self) -> None:
        """Stop spinning and shut the probe's context down."""
        self._running = False
        self._thread.join(timeout=2.0)
        self._executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def _pdeathsig_hook() -> Callable[[], None] | None:
    """A pre-exec hook: SIGTERM to the child when the supervisor dies (Linux PR_SET_PDEATHSIG).

    prctl is resolved here, in the parent, so the forked child only makes one C call.
    """
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    prctl = ctypes.CDLL(None, use_errno=True).prctl
    pr_set_pdeathsig, sigterm = ctypes.c_int(1), ctypes.c_ulong(int(signal.SIGTERM))
    return lambda: prctl(pr_set_pdeathsig, sigterm)


_DIE_WITH_PARENT = _pdeathsig_hook()


class NodeProcess:
    """A running child: the process, its spec and its log file."""

    def __init__(self, spec: NodeSpec, argv: list[str], env: dict[str, str],
                 log_path: Path) -> None:
        self.spec = spec
        self.argv = argv
        self.log_path = log_path
        self._log = open(log_path, "w", encoding="utf-8")  # noqa: SIM115 - closed in stop()
        # Own session: a terminal Ctrl-C reaches only the supervisor, which forwards it.
        # If the supervisor itself is killed, the kernel sends the child SIGTERM.
        self.proc = subprocess.Popen(argv, stdout=self._log, stderr=subprocess.STDOUT, env=env,
                                     start_new_session=True,
                                     preexec_fn=_DIE_WITH_PARENT)  # noqa: PLW1509
        self.stop_signal: str | None = None

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_tail(self, n_lines: int = 8) -> str:
        self._log.flush()
        try:
            lines = self.log_path.read_text(encoding="utf-8", errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-n_lines:])

    def stop(self, grace_s: float) -> int:
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit code."""
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 2.0),
                            (signal.SIGKILL, 5.0)):
            if not self.alive:
                break
            self.stop_signal = sig.name
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=wait_s)
        self._log.close()
        return int(self.proc.wait())


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM and SIGINT raise KeyboardInterrupt (main thread only).

    SIGINT too, explicitly (as ``ros2 launch`` does): a process started as a background job
    of a non-interactive shell (``make demo &`` in a script, a CI runner) inherits SIGINT
    *ignored*, and Python then never installs its Ctrl-C handler — the supervisor would not
    stop on SIGINT (seen: tests/test_supervisor.py's SIGINT case hung under such a runner).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    old_term = signal.signal(signal.SIGTERM, handler)
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old_term)
        signal.signal(signal.SIGINT, old_int)


class Supervisor:
    """Starts a stack of nodes, watches it, stops it.

    Use as a context manager so the children are always stopped::

        with Supervisor(default_stack(), params_file=..., log_dir=..., domain_id=d) as sup:
            sup.start()
            sup.wait_until(lambda: sup.probe.count("/scan") > 10, 20.0, "scans")
    """

    def __init__(self, specs: Sequence[NodeSpec], *, domain_id: int, log_dir: str | os.PathLike[str],
                 params_file: str | os.PathLike[str] | None = DEFAULT_PARAMS_FILE,
                 start_timeout_s: float = 30.0, grace_s: float = 5.0, poll_s: float = 0.05,
                 log: Callable[[str], None] | None = None, namespace: str = "",
                 shared_params: Mapping[str, Any] | None = None,
                 follow_clock: bool = False) -> None:
        self.namespace = ("/" + namespace.strip("/")) if namespace.strip("/") else ""
        self.shared_params = dict(shared_params or {})
        self.follow_clock = follow_clock
        if follow_clock:
            specs = [clock_follower(s) for s in specs]
        self.specs = list(specs)
        names = [s.name for s in self.specs]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate node names in {names}")
        self.domain_id = int(domain_id)
        self.log_dir = Path(log_dir)
        self.params_file = None if params_file is None else Path(params_file)
        self.start_timeout_s = start_timeout_s
        self.grace_s = grace_s
        self.poll_s = poll_s
        self._log = log or (lambda s: print(f"[supervisor] {s}", flush=True))
        self.processes: dict[str, NodeProcess] = {}
        self.exit_codes: dict[str, int] = {}
        self._stopping: set[str] = set()
        self.probe: GraphProbe | None = None

    # --- context manager ---------------------------------------------------------------
    def __enter__(self) -> Supervisor:  # noqa: PYI034
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.probe = GraphProbe(self.domain_id)
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        if self.probe is not None:
            self.probe.close()
            self.probe = None

    # --- starting ----------------------------------------------------------------------
    def command_for(self, spec: NodeSpec) -> list[str]:
        """The argv ``ros2 run`` would execute for ``spec``, with the stack's arguments."""
        if spec.command is not None:
            argv = list(spec.command)
        else:
            from agv_msgs_py.ros_run import ExecutableNotFound, resolve_executable

            try:
                argv = [resolve_executable(spec.package, spec.executable)]
            except ExecutableNotFound as exc:
                raise StackError(f"node '{spec.name}': {exc}") from None
        if not spec.ros_node:
            return argv
        argv += ["--ros-args", "-r", f"__node:={spec.name}"]
        if self.rewrites_params:
            argv += ["-r", f"__ns:={self.namespace}"] if self.namespace else []
            argv += ["--params-file", str(self.rewritten_params_file())]
            for a, b in spec.remaps.items():
                argv += ["-r", f"{a}:={b}"]
            return argv
        if self.params_file is not None:
            argv += ["--params-file", str(self.params_file)]
        # Scoped to the node: rcl applies a file's node section over an unscoped -p (a /**
        # assignment) once the file has a /** section of its own.
        for k, v in spec.params.items():
            argv += ["-p", f"{spec.name}:{k}:={param_literal(v)}"]
        for a, b in spec.remaps.items():
            argv += ["-r", f"{a}:={b}"]
        return argv

    @property
    def rewrites_params(self) -> bool:
        """A namespace, shared parameters or a followed clock: one rewritten params file."""
        return bool(self.namespace or self.shared_params or self.follow_clock)

    def rewritten_params_file(self) -> Path:
        """``<log_dir>/params.yaml``: the stack file with ``/**/<node>`` sections, each
        spec's overrides merged in and the shared parameters in ``/**``."""
        import yaml

        sections = (load_stack_sections(self.params_file) if self.params_file is not None
                    else {})
        wildcard = {**sections.pop(WILDCARD, {}), **self.shared_params}
        doc: dict[str, Any] = {WILDCARD: {"ros__parameters": wildcard}}
        for spec in self.specs:
            if spec.ros_node:
                params = {**sections.get(spec.name, {}), **spec.params}
                doc[f"/**/{spec.name}"] = {"ros__parameters": params}
        path = self.log_dir / "params.yaml"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
        return path

    def resolve(self, topic: str) -> str:
        """A stack topic as this stack's nodes publish it (``/scan`` → ``/agv1/scan``)."""
        return resolve_topic(node_topic(topic), self.namespace or "/")

    def launch(self, spec: NodeSpec) -> NodeProcess:
        """Start one node process (no waiting)."""
        from agv_msgs_py.ros_run import loopback_environment

        env = loopback_environment(domain_id=self.domain_id)
        env["RCUTILS_CONSOLE_OUTPUT_FORMAT"] = "[{severity}] [{time}] [{name}]: {message}"
        proc = NodeProcess(spec, self.command_for(spec), env, self.log_dir / f"{spec.name}.log")
        self.processes[spec.name] = proc
        self._log(f"started {spec.name} (pid {proc.proc.pid}): {' '.join(proc.argv)}")
        return proc

    def restart(self, name: str) -> NodeProcess:
        """Start node ``name`` again (after it died or was stopped) and wait for its topics.

        The other nodes keep running; the supervisor watches the new process from now on.
        """
        spec = next((s for s in self.specs if s.name == name), None)
        if spec is None:
            raise KeyError(f"no node named {name!r} in this stack")
        old = self.processes.get(name)
        if old is not None and old.alive:
            old.stop(grace_s=5.0)
        self._stopping.discard(name)
        self.exit_codes.pop(name, None)
        proc = self.launch(spec)
        self.wait_for_graph(spec)
        return proc

    def start(self) -> None:
        """Start the first node and wait for its topics (the recorder of the default stack,
        so that nothing is missed), then all the others at once and wait for each one's.

        The nodes need no start order among themselves (the tracker holds the AGV until it
        has a pose, ekf_slam waits for joint states); starting them together lets their
        imports and DDS discovery overlap (tests/test_namespaced_stacks.py, 8 nodes on this
        2-core machine: up in 19 s one after the other, in 10 s this way).
        """
        if not self.specs:
            return
        first, *rest = self.specs
        self.launch(first)
        self.wait_for_graph(first)
        for spec in rest:
            self.launch(spec)
        for spec in rest:
            self.wait_for_graph(spec)

    def wait_for_graph(self, spec: NodeSpec, timeout_s: float | None = None) -> None:
        """Wait until ``spec``'s node is on the graph and its topics have publishers."""
        probe = self._require_probe()
        timeout = self.start_timeout_s if timeout_s is None else timeout_s
        t0 = time.monotonic()

        fqn = f"{self.namespace}/{spec.name}"

        def missing() -> list[str]:
            out = []
            if spec.ros_node and fqn not in probe.node_fqns():
                out.append(f"node {spec.name}")
            out += [self.resolve(t) for t in spec.publishes
                    if not probe.has_publisher(self.resolve(t))]
            return out

        self.wait_until(lambda: not missing(), timeout, f"{spec.name} start-up",
                        missing=lambda: [f"{m} (from {spec.name})" if m.startswith("/") else m
                                         for m in missing()])
        self._log(f"{spec.name} is up ({time.monotonic() - t0:.1f} s)")

    def wait_for_data(self, topics: Sequence[str], timeout_s: float, what: str = "data",
                      min_count: int = 1) -> None:
        """Wait until every topic in ``topics`` delivered ``min_count`` messages."""
        probe = self._require_probe()
        for t in topics:
            probe.watch(t)

        def missing() -> list[str]:
            probe.poll()
            return [t for t in topics if probe.count(t) < min_count]

        self.wait_until(lambda: not missing(), timeout_s, what, missing=missing)

    # --- running -------------------------------------------------------------------------
    def check_alive(self) -> None:
        """Raise :class:`NodeDied` for the first child that exited unexpectedly."""
        for name, p in self.processes.items():
            if name not in self._stopping and not p.alive:
                self._stopping.add(name)
                self.exit_codes[name] = int(p.proc.returncode)
                raise NodeDied(name, int(p.proc.returncode), p.log_tail())

    def wait_until(self, predicate: Callable[[], bool], timeout_s: float, what: str,
                   missing: Callable[[], Sequence[str]] | None = None) -> None:
        """Poll ``predicate`` and the children until it holds or ``timeout_s`` passes."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.check_alive()
            if self.probe is not None:
                self.probe.poll()
            if predicate():
                return
            if time.monotonic() >= deadline:
                raise TopicTimeout(what, timeout_s, list(missing() if missing else [what]))
            time.sleep(self.poll_s)

    def run_for(self, duration_s: float | None) -> None:
        """Keep the stack running (watching the children) for ``duration_s`` or forever."""
        end = float("inf") if duration_s is None else time.monotonic() + duration_s
        while time.monotonic() < end:
            self.check_alive()
            time.sleep(min(0.2, max(end - time.monotonic(), 0.0)))

    # --- stopping --------------------------------------------------------------------------
    def stop(self) -> dict[str, int]:
        """Stop every child in reverse start order (SIGINT → SIGTERM → SIGKILL)."""
        for name in reversed(list(self.processes)):
            p = self.processes[name]
            was_alive = p.alive
            self._stopping.add(name)
            code = p.stop(self.grace_s)
            if name not in self.exit_codes:
                self.exit_codes[name] = code
            if was_alive:
                how = "" if p.stop_signal == "SIGINT" else f" (needed {p.stop_signal})"
                self._log(f"stopped {name}: exit code {code}{how}")
        return dict(self.exit_codes)

    def unclean_stops(self) -> list[str]:
        """Nodes that did not exit 0 on SIGINT (after :meth:`stop`)."""
        bad = []
        for name, p in self.processes.items():
            code = self.exit_codes.get(name)
            if p.stop_signal not in (None, "SIGINT") or code not in (0, -signal.SIGINT):
                bad.append(f"{name} (exit code {code}, stopped by {p.stop_signal or 'itself'})")
        return bad

    def _require_probe(self) -> GraphProbe:
        if self.probe is None:
            raise RuntimeError("use the Supervisor as a context manager (with Supervisor(...))")
        return self.probe


@contextlib.contextmanager
def reserved_domain(domain_id: int | None = None) -> Iterator[int]:
    """``domain_id``, else ``$ROS_DOMAIN_ID``, else one reserved via domain_coordinator."""
    if domain_id is None and os.environ.get("ROS_DOMAIN_ID"):
        domain_id = int(os.environ["ROS_DOMAIN_ID"])
    if domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(domain_id)
        yield domain_id
        return
    from domain_coordinator import domain_id as reserve

    with reserve() as did:
        os.environ["ROS_DOMAIN_ID"] = str(did)
        yield int(did)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: bring the default stack up and keep it running until Ctrl-C."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params-file", default=str(DEFAULT_PARAMS_FILE))
    ap.add_argument("--out", default="out/stack", help="folder for logs/<node>.log")
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--only", nargs="+", metavar="NODE", help="start only these nodes")
    ap.add_argument("--duration", type=float, default=None, help="wall seconds, then stop")
    ap.add_argument("--start-timeout", type=float, default=30.0)
    ap.add_argument("--namespace", default="", help="run the stack in this namespace (/agv1)")
    ap.add_argument("--frame-prefix", default=None,
                    help="robot.frame_prefix (default: the namespace, 'agv1/')")
    ap.add_argument("--follow-clock", action="store_true",
                    help="a second simulated robot in a graph that has a /clock: its simulator "
                         "follows that clock instead of publishing one")
    args = ap.parse_args(argv)
    ns = args.namespace.strip("/")
    prefix = args.frame_prefix if args.frame_prefix is not None else (f"{ns}/" if ns else "")
    shared = {"robot.frame_prefix": prefix} if prefix else {}
    specs = default_stack()
    if args.only:
        unknown = sorted(set(args.only) - {s.name for s in specs})
        if unknown:
            ap.error(f"unknown node(s) {unknown}; known: {[s.name for s in specs]}")
        specs = [s for s in specs if s.name in args.only]
    try:
        with sigterm_as_interrupt(), reserved_domain(args.domain_id) as did, Supervisor(
                specs, domain_id=did, log_dir=Path(args.out) / "logs",
                params_file=args.params_file, start_timeout_s=args.start_timeout,
                namespace=args.namespace, shared_params=shared,
                follow_clock=args.follow_clock) as sup:
            print(f"[supervisor] ROS_DOMAIN_ID={did}, logs in {Path(args.out) / 'logs'}")
            sup.start()
            print("[supervisor] stack is up; Ctrl-C stops it")
            sup.run_for(args.duration)
    except KeyboardInterrupt:
        print("[supervisor] interrupted: stack stopped", file=sys.stderr)
        return EXIT_INTERRUPTED
    except StackError as exc:
        print(f"[supervisor] FAILED: {exc}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
