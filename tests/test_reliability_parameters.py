"""Bad parameters, at start-up and at run time, for every node (real processes).

Design notes: ``docs/design.md`` (tests/test_reliability_parameters.py).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters

pytestmark = pytest.mark.integration

START_TIMEOUT_S = 30.0
REPO_ROOT = Path(__file__).resolve().parents[1]

REFUSED = [
    # (package, executable, params, parameter named, words of the reason)
    ("agv_slam", "ekf_slam", {"noise.range_sigma_m": -0.01}, "noise.range_sigma_m", "1e-05"),
    ("agv_slam", "ekf_slam", {"landmarks.max_count": "sixty"}, "landmarks.max_count", "int"),
    ("agv_slam", "ekf_slam", {"landmarks.detection_probability": [0.9, 0.9]},
     "landmarks.detection_probability", "range bins"),
    ("agv_slam", "ekf_slam", {"association.gate_chi2": 50.0},
     "association.gate_chi2", "must be below new_landmark_chi2"),
    ("agv_slam", "ekf_slam", {"robot.left_wheel_joint": "w", "robot.right_wheel_joint": "w"},
     "robot.right_wheel_joint", "must differ"),
    ("agv_slam", "ekf_slam", {"mode": "localization"}, "map.file", "needs a map file"),
    ("agv_slam", "ekf_slam", {"map.file": "/nonexistent/hall.yaml"}, "map.file",
     "cannot read"),
    ("agv_slam", "landmark_detector", {"rod_diameter_m": 5.0}, "rod_diameter_m", "1.0"),
    ("agv_slam", "landmark_detector", {"method": "hough"}, "method", "not one of"),
    ("agv_control", "backstepping_tracker", {"k1": "fast"}, "k1", "expected a number"),
    ("agv_control", "backstepping_tracker", {"k2": 0.0}, "k2", "must be > 0"),
    ("agv_control", "backstepping_tracker", {"max_linear_accel_m_s2": 0.1},
     "max_linear_accel_m_s2", "below the trajectory"),
    ("agv_hw_sim", "agv_sim", {"joint_states_rate_hz": 400.0}, "joint_states_rate_hz",
     "physics_rate_hz"),
    ("agv_hw_sim", "agv_sim", {"robot.wheel_radius_m": -1.0}, "robot.wheel_radius_m", ""),
    ("agv_hw_sim", "record", {"compression": "gzip"}, "compression", "not one of"),
    ("agv_hw_sim", "record", {"chunk_size_bytes": 10}, "chunk_size_bytes", "4096"),
    # names no node declares: rclpy would ignore them
    ("agv_hw_sim", "agv_sim", {"whel_radius_m": 0.2}, "whel_radius_m", "unknown parameter"),
    ("agv_slam", "landmark_detector", {"rod_diameter": 0.05}, "rod_diameter",
     "unknown parameter"),
    ("agv_slam", "ekf_slam", {"robot.whel_radius_m": 0.2, "initail_x_m": 1.0},
     "'initail_x_m', 'robot.whel_radius_m'", "unknown parameters"),
    ("agv_control", "backstepping_tracker", {"backstepping_tracker:k4": 1.0}, "k4",
     "unknown parameter"),
    ("agv_hw_sim", "record", {"outptu": "x.mcap"}, "outptu", "unknown parameter"),
]


@pytest.mark.parametrize(("pkg", "exe", "params", "name", "why"), REFUSED,
                         ids=[f"{c[1]}-{c[3]}-{i}" for i, c in enumerate(REFUSED)])
def test_bad_parameter_refuses_to_start_naming_it(launch: Any, pkg: str, exe: str,
                                                  params: dict[str, Any], name: str,
                                                  why: str) -> None:
    proc = launch(pkg, exe, params=params)
    assert proc.proc.wait(timeout=START_TIMEOUT_S) == 2
    log = proc.log_text()
    lines = [ln for ln in log.splitlines() if "refusing to start" in ln]
    assert len(lines) == 1, log
    assert name in lines[0] and why in lines[0], lines[0]
    assert "Traceback" not in log


STACK_YAML = Path(__file__).resolve().parents[1] / "bringup" / "stack.yaml"


def _stack_with(tmp_path: Path, edit: Any) -> Path:
    doc = yaml.safe_load(STACK_YAML.read_text(encoding="utf-8"))
    edit(doc)
    out = tmp_path / "params.yaml"
    out.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return out


def test_a_typo_in_the_params_file_refuses_the_start_naming_it(launch: Any,
                                                               tmp_path: Path) -> None:
    def typo(doc: dict[str, Any]) -> None:
        doc["/**/backstepping_tracker"]["ros__parameters"]["cruise_sped_m_s"] = 0.4

    proc = launch("agv_control", "backstepping_tracker", name="backstepping_tracker",
                  params_file=_stack_with(tmp_path, typo))
    assert proc.proc.wait(timeout=START_TIMEOUT_S) == 2
    lines = [ln for ln in proc.log_text().splitlines() if "refusing to start" in ln]
    assert len(lines) == 1 and "'cruise_sped_m_s'" in lines[0], lines


def test_a_wildcard_key_for_another_node_is_not_refused(launch: Any, probe: Any,
                                                        tmp_path: Path) -> None:
    """/** carries robot.* for the robot nodes and here a tracker key: record has neither
    and starts; the robot description's own group is still checked (the cases above)."""
    def shared(doc: dict[str, Any]) -> None:
        doc["/**"]["ros__parameters"]["pose_topic"] = "/slam/odom"

    params = _stack_with(tmp_path, shared)
    probe.watch("/slam/status", DiagnosticStatus)
    ekf = launch("agv_slam", "ekf_slam", name="ekf_slam", params_file=params,
                 params={"ekf_slam:use_sim_time": False})
    rec = launch("agv_hw_sim", "record", name="record", params_file=params,
                 params={"record:output": str(tmp_path / "r.mcap"), "record:use_sim_time": False})
    probe.wait_for_count("/slam/status", 1, START_TIMEOUT_S)
    probe.wait_for(lambda: "recording" in rec.log_text(), START_TIMEOUT_S, "record started")
    assert ekf.alive and rec.alive, (ekf.log_text(), rec.log_text())


def _value(v: Any) -> ParameterValue:
    if isinstance(v, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=v)
    if isinstance(v, int):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=v)
    if isinstance(v, float):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v)
    return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=str(v))


#: A parameter request unanswered this long is sent again [s, wall]: a service can be
#: ready (its request reader matched) before the client's response reader is matched on
#: the server's side, and FastDDS then drops the response ("failed to send response
#: (timeout)", seen once in CI on a namespaced agv_sim); get and set are idempotent here.
CALL_RETRY_S = 2.0


def _call(probe: Any, node: str, srv: Any, req: Any) -> Any:
    client = probe.node.create_client(srv, f"/{node}/{'set' if srv is SetParameters else 'get'}"
                                           "_parameters")
    assert client.wait_for_service(timeout_sec=START_TIMEOUT_S), node
    deadline = time.monotonic() + 10.0
    while True:
        fut = client.call_async(req)
        try:
            probe.wait_for(fut.done, max(0.1, min(CALL_RETRY_S, deadline - time.monotonic())),
                           f"{node} parameter service")
            return fut.result()
        except AssertionError:
            client.remove_pending_request(fut)
            if time.monotonic() >= deadline:
                raise


def set_param(probe: Any, node: str, name: str, value: Any) -> Any:
    req = SetParameters.Request(parameters=[ParameterMsg(name=name, value=_value(value))])
    return _call(probe, node, SetParameters, req).results[0]


def get_param(probe: Any, node: str, name: str) -> Any:
    return _call(probe, node, GetParameters, GetParameters.Request(names=[name])).values[0]


RUNTIME = {
    "ekf_slam": ("agv_slam", [
        ("noise.range_sigma_m", -1.0, "noise.range_sigma_m"),
        ("noise.range_sigma_m", "wide", "noise.range_sigma_m"),
        ("association.gate_chi2", 40.0, "new_landmark_chi2"),
        ("landmarks.max_count", 5, "read-only"),
        ("robot.wheel_radius_m", 0.2, "read-only"),
    ], ("noise.range_sigma_m", 0.02)),
    "agv_sim": ("agv_hw_sim", [
        ("cmd_timeout_s", 0.0, "cmd_timeout_s"),
        ("real_time_factor", 3.0, "read-only"),
    ], ("cmd_timeout_s", 1.0)),
}


@pytest.mark.parametrize("node", list(RUNTIME))
def test_runtime_updates_are_validated_and_the_node_keeps_running(launch: Any, probe: Any,
                                                                  node: str) -> None:
    pkg, cases, good = RUNTIME[node]
    proc = launch(pkg, node)
    for name, value, why in cases:
        before = get_param(probe, node, name)
        res = set_param(probe, node, name, value)
        assert not res.successful, (name, value)
        assert why in res.reason.lower() or why in res.reason, res.reason
        assert get_param(probe, node, name) == before  # kept, not clamped
    if good is not None:
        res = set_param(probe, node, *good)
        assert res.successful, res.reason
        assert get_param(probe, node, good[0]).double_value == good[1]
    assert proc.alive


def test_a_node_started_by_hand_in_a_namespace_gets_its_section_of_the_stack_file(
        launch: Any, probe: Any, tmp_path: Path) -> None:
    """``-r __ns:=/agv1 --params-file bringup/stack.yaml``: the ``/**/agv_sim`` section applies
    (real_time_factor 1.5, not the node's 1.0); a file keyed for the root namespace only
    (plain ``agv_sim:``) makes the node say that its section does not apply."""
    stack = REPO_ROOT / "bringup" / "stack.yaml"
    sim = launch("agv_hw_sim", "agv_sim", params_file=stack, remaps={"__ns": "/agv1"})
    assert get_param(probe, "agv1/agv_sim", "real_time_factor").double_value == 1.5
    assert "[params_file]" not in sim.log_text()
    assert sim.stop() == 0  # (the second node's log takes the same file name)

    doc = yaml.safe_load(stack.read_text(encoding="utf-8"))
    doc["agv_sim"] = doc.pop("/**/agv_sim")
    plain = tmp_path / "plain.yaml"
    plain.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    other = launch("agv_hw_sim", "agv_sim", params_file=plain, remaps={"__ns": "/agv2"})
    assert get_param(probe, "agv2/agv_sim", "real_time_factor").double_value == 1.0
    probe.wait_for(lambda: "[params_file]" in other.log_text(), 10.0, "the [params_file] warning")
    assert "'agv_sim'" in other.log_text() and "'/**/agv_sim'" in other.log_text()
    assert other.alive
