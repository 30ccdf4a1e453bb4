"""The bringup supervisor with tiny stand-in nodes: waits, dead nodes, missing topics, Ctrl-C."""

from __future__ import annotations

import contextlib
import math
import os
import queue
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from bringup.supervisor import (
    NodeDied,
    NodeSpec,
    Supervisor,
    TopicTimeout,
    default_stack,
    param_literal,
)

REPO_ROOT = Path(__file__).resolve().parents[1]

# A stand-in node: ``standin.py <topic|-> [marker_file]`` publishes std_msgs/String on
# <topic> at 20 Hz (or nothing for "-") and runs in agv_msgs_py.node_runtime.run_node, as the
# nodes do; when a signal ended its spin it writes "SIGINT" to marker_file on destruction.
STANDIN = textwrap.dedent("""
    import sys
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import String
    from agv_msgs_py import node_runtime

    args = rclpy.utilities.remove_ros_args(sys.argv)
    topic = args[1]
    marker = args[2] if len(args) > 2 else None

    class Standin(Node):
        def __init__(self):
            super().__init__("standin")
            if topic != "-":
                pub = self.create_publisher(String, topic, 10)
                self.create_timer(0.05, lambda: pub.publish(String(data="hi")))

        def destroy_node(self):
            if marker and node_runtime.interrupts_received():
                with open(marker, "w") as fh:
                    fh.write("SIGINT")
            super().destroy_node()

    sys.exit(node_runtime.run_node(Standin, executable="standin", description="stand-in"))
""")


@pytest.fixture
def standin(tmp_path: Path) -> Path:
    path = tmp_path / "standin.py"
    path.write_text(STANDIN)
    return path


def spec(name: str, script: Path, topic: str = "-", publishes: tuple[str, ...] = (),
         marker: Path | None = None) -> NodeSpec:
    cmd = [sys.executable, str(script), topic] + ([str(marker)] if marker else [])
    return NodeSpec(name, "standin", "standin", publishes=publishes, command=tuple(cmd))


def test_command_is_ros2_run_with_stack_arguments(tmp_path: Path) -> None:
    s = NodeSpec("ekf_slam", "agv_slam", "ekf_slam", params={"use_sim_time": True, "k": 1.5,
                                                               "names": ["a", "b"]},
                 remaps={"/odom": "/slam/odom"}, command=("/bin/ekf",))
    sup = Supervisor([s], domain_id=161, log_dir=tmp_path, params_file=tmp_path / "stack.yaml")
    assert sup.command_for(s) == [
        "/bin/ekf", "--ros-args", "-r", "__node:=ekf_slam",
        "--params-file", str(tmp_path / "stack.yaml"),
        "-p", "ekf_slam:use_sim_time:=true", "-p", "ekf_slam:k:=1.5",
        "-p", "ekf_slam:names:=[a,b]",
        "-r", "/odom:=/slam/odom",
    ]
    assert param_literal("") == "''"
    assert param_literal(3) == "3"


def test_default_stack_order_and_duplicates(tmp_path: Path) -> None:
    names = [s.name for s in default_stack()]
    assert names == ["record", "agv_sim", "robot_state", "landmark_detector", "ekf_slam",
                     "backstepping_tracker"]
    with pytest.raises(ValueError, match="duplicate node names"):
        Supervisor([NodeSpec("a", "p", "e"), NodeSpec("a", "p", "f")], domain_id=161,
                   log_dir=tmp_path)


@pytest.mark.integration
def test_waits_for_topics_then_stops_cleanly(ros_domain: int, tmp_path: Path,
                                             standin: Path) -> None:
    specs = [spec("talker_a", standin, "/a", publishes=("/a",)),
             spec("talker_b", standin, "/b", publishes=("/b",))]
    with Supervisor(specs, domain_id=ros_domain, log_dir=tmp_path / "logs", params_file=None,
                    start_timeout_s=30.0) as sup:
        sup.start()
        assert sup.probe is not None
        assert sup.probe.has_publisher("/a") and sup.probe.has_publisher("/b")
        assert {"talker_a", "talker_b"} <= sup.probe.node_names()
        sup.wait_for_data(["/a", "/b"], timeout_s=20.0, min_count=3)
        assert sup.probe.last("/b").data == "hi"
        assert sup.probe.count("/a") >= 3
    assert sup.exit_codes == {"talker_a": 0, "talker_b": 0}
    assert sup.unclean_stops() == []
    assert (tmp_path / "logs" / "talker_a.log").exists()


@pytest.mark.integration
def test_names_a_node_that_died(ros_domain: int, tmp_path: Path, standin: Path) -> None:
    crasher = NodeSpec("crasher", "x", "x", publishes=("/never",), command=(
        sys.executable, "-c", "import sys, time; print('boom'); time.sleep(0.3); sys.exit(3)"))
    with Supervisor([spec("talker", standin, "/a", publishes=("/a",)), crasher],
                    domain_id=ros_domain, log_dir=tmp_path, params_file=None) as sup:
        with pytest.raises(NodeDied, match=r"node 'crasher' died \(exit code 3\)[\s\S]*boom"):
            sup.start()
        assert sup.processes["talker"].alive
    assert sup.exit_codes["crasher"] == 3
    assert not sup.processes["talker"].alive


@pytest.mark.integration
def test_names_a_topic_that_never_appeared(ros_domain: int, tmp_path: Path,
                                           standin: Path) -> None:
    s = spec("talker", standin, "/a", publishes=("/a", "/missing"))
    with Supervisor([s], domain_id=ros_domain, log_dir=tmp_path, params_file=None,
                    start_timeout_s=4.0) as sup:
        with pytest.raises(TopicTimeout, match=r"talker start-up.*: /missing \(from talker\)$"):
            sup.start()
        with pytest.raises(TopicTimeout, match=r"scans.*/nothing$"):
            sup.wait_for_data(["/a", "/nothing"], timeout_s=3.0, what="scans")
        assert sup.probe is not None and sup.probe.count("/a") > 0


DRIVER = textwrap.dedent("""
    import sys
    from bringup.supervisor import NodeSpec, Supervisor, sigterm_as_interrupt
    specs = [NodeSpec(n, "s", "s", publishes=("/" + n,),
                      command=(sys.executable, {standin!r}, "/" + n, {tmp!r} + "/" + n + ".sigint"))
             for n in ("first", "second")]
    try:
        with sigterm_as_interrupt(), Supervisor(specs, domain_id={domain}, log_dir={tmp!r},
                                                params_file=None) as sup:
            sup.start()
            print("UP", *[p.proc.pid for p in sup.processes.values()], flush=True)
            sup.run_for(None)
    except KeyboardInterrupt:
        print("INTERRUPTED", sup.exit_codes, flush=True)
        sys.exit(130)
""")


@pytest.mark.integration
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_forwards_ctrl_c_to_every_node(ros_domain: int, tmp_path: Path, standin: Path,
                                       sig: signal.Signals) -> None:
    code = DRIVER.format(standin=str(standin), tmp=str(tmp_path), domain=ros_domain)
    # The driver imports `bringup` from the repo root, as pytest does (pytest.ini pythonpath).
    path = os.pathsep.join(p for p in (str(REPO_ROOT), os.environ.get("PYTHONPATH", "")) if p)
    drv = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True,
                           env={**os.environ, "PYTHONPATH": path})
    lines: queue.Queue[str] = queue.Queue()
    assert drv.stdout is not None
    reader = threading.Thread(target=lambda: [lines.put(ln) for ln in drv.stdout], daemon=True)
    reader.start()
    seen: list[str] = []
    try:
        deadline = time.monotonic() + 45.0
        while not (seen and seen[-1].startswith("UP")):
            remaining = deadline - time.monotonic()
            assert remaining > 0, f"stack never came up: {seen}"
            with contextlib.suppress(queue.Empty):
                seen.append(lines.get(timeout=min(remaining, 0.5)))
        pids = [int(p) for p in seen[-1].split()[1:]]
        drv.send_signal(sig)
        drv.wait(timeout=30.0)
    finally:
        if drv.poll() is None:
            drv.kill()
    reader.join(timeout=5.0)
    while not lines.empty():
        seen.append(lines.get())
    rest = "".join(seen)
    assert drv.returncode == 130, rest
    assert "INTERRUPTED {'second': 0, 'first': 0}" in rest
    for n in ("first", "second"):
        assert (tmp_path / f"{n}.sigint").read_text() == "SIGINT"
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


# --- the shipped stack YAML -------------------------------------------------------------
def _node_configs() -> dict[str, type]:
    """The config dataclass each node of the stack declares (sub-configurations included)."""
    from agv_control.tracker_core import TrackerConfig
    from agv_hw_sim.live_view_core import LiveViewConfig
    from agv_hw_sim.record_core import RecordConfig
    from agv_hw_sim.sim_core import SimConfig
    from agv_msgs_py.urdf import RobotStateConfig
    from agv_slam.detector_base import DetectorConfig
    from agv_slam.slam_config import SlamConfig

    return {"record": RecordConfig, "agv_sim": SimConfig, "robot_state": RobotStateConfig,
            "landmark_detector": DetectorConfig, "ekf_slam": SlamConfig,
            "backstepping_tracker": TrackerConfig, "live_view": LiveViewConfig}


def test_stack_yaml_is_valid_for_every_node() -> None:
    from agv_msgs_py.config import config_from_mapping, parameter_fields
    from bringup.supervisor import DEFAULT_PARAMS_FILE, WILDCARD, load_stack_sections

    sections = load_stack_sections(DEFAULT_PARAMS_FILE)
    wildcard = sections.pop(WILDCARD)
    # the default stack's nodes and the live view make demo adds
    assert sorted(sections) == sorted([s.name for s in default_stack()] + ["live_view"])
    declared: set[str] = set()
    for node, cls in _node_configs().items():
        params = dict(sections[node])
        assert params.pop("use_sim_time") is (node != "agv_sim"), node
        config_from_mapping(cls, params, strict=True)  # raises ConfigError on a typo
        names = {name for name, _, _ in parameter_fields(cls)}
        declared |= names
    # A /** parameter no node declares would be ignored by every node: a typo.
    assert set(wildcard) <= declared, sorted(set(wildcard) - declared)


@pytest.mark.integration
def test_overrides_win_over_the_stack_file_and_its_wildcard_reaches_the_node(
        ros_domain: int, tmp_path: Path) -> None:
    """rcl's reading of the supervisor's command line: the node's -p over its file section."""
    import dataclasses

    import rclpy
    from rclpy.node import Node

    from bringup.supervisor import DEFAULT_PARAMS_FILE

    spec = dataclasses.replace(next(s for s in default_stack() if s.name == "agv_sim"),
                               params={"real_time_factor": 3.0}, command=("agv_sim",))
    argv = Supervisor([spec], domain_id=ros_domain, log_dir=tmp_path,
                      params_file=DEFAULT_PARAMS_FILE).command_for(spec)
    context = rclpy.Context()
    rclpy.init(args=argv, context=context, domain_id=ros_domain)
    try:
        node = Node("not_remapped", context=context)
        assert node.get_name() == "agv_sim"
        assert node.declare_parameter("real_time_factor", 1.0).value == 3.0  # file: 1.5
        assert node.declare_parameter("physics_rate_hz", 1.0).value == 200.0  # file section
        assert node.declare_parameter("robot.laser_mount_x_m", 0.0).value == 0.45  # /**
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_demo_plan_starts_sim_and_ekf_at_the_trajectory_start(tmp_path: Path) -> None:
    from bringup import demo
    from bringup.supervisor import DEFAULT_PARAMS_FILE, load_stack

    stack = load_stack(DEFAULT_PARAMS_FILE)
    args = demo.parse_args(["--trajectory", "circle", "--pose-source", "ground_truth",
                            "--rate", "2", "--output", str(tmp_path)])
    plan = demo.make_plan(args, stack)
    params = {s.name: dict(s.params) for s in plan.specs}
    # circle of radius 3 m starts at (0, −3) heading +x (agv_control.trajectories).
    assert plan.start_pose == pytest.approx((0.0, -3.0, 0.0))
    for node in ("agv_sim", "ekf_slam"):
        assert (params[node]["initial_x_m"], params[node]["initial_y_m"],
                params[node]["initial_yaw_rad"]) == pytest.approx(plan.start_pose)
    assert params["agv_sim"]["real_time_factor"] == 2.0
    assert params["backstepping_tracker"] == {"trajectory": "circle",
                                              "pose_topic": "ground_truth"}
    assert params["record"]["output"] == str((tmp_path / "demo.mcap").resolve())
    # 2π·3 m at 0.5 m/s plus the raised-cosine ramps: a little over 37.7 s.
    assert 2 * math.pi * 3 / 0.5 < plan.duration_s < 2 * math.pi * 3 / 0.5 + 4.0


def test_trajectory_end_needs_the_end_pose_late_enough_and_the_tail() -> None:
    from bringup import demo

    end = demo.TrajectoryEnd((0.0, -3.0, 0.0), duration_s=70.0, tail_s=1.0)
    end.on_reference(10.0, (0.0, -3.0, 0.0))  # the start of a loop = its end pose
    end.on_reference(30.0, (0.0, -3.0, 0.0))  # at the end pose, but only 20 s in
    end.on_clock(40.0)
    assert not end.done()
    end.on_reference(75.0, (0.0, -3.0005, 0.001))  # 65 s in (≥ 90 %), within tolerance
    end.on_clock(75.9)
    assert not end.done()  # the tail is not recorded yet
    end.on_clock(76.0)
    assert end.done()
