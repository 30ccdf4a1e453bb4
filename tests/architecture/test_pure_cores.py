"""Pure core, thin node: every module of the four packages that is not a ``*_node.py`` and
not one of the named ROS adapters imports no rclpy and no message package; the closed loop
and the metrics neither."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("agv_msgs_py", "agv_hw_sim", "agv_slam", "agv_control")
ROS_PACKAGES = ("rclpy", "sensor_msgs", "geometry_msgs", "nav_msgs", "std_msgs", "rosgraph_msgs",
                "visualization_msgs", "diagnostic_msgs", "tf2_msgs", "std_srvs",
                "agv_interfaces", "action_msgs")
#: The modules whose job is to talk ROS: message conversions, QoS, the node runtime and
#: parameter binding, the bag reader's message (de)serialization, the offline tools that
#: write messages. Everything else is a core.
ROS_ADAPTERS = {
    "agv_msgs_py.conversions": "numpy <-> ROS messages",
    "agv_msgs_py.qos": "rclpy QoS profiles per topic",
    "agv_msgs_py.node_runtime": "rclpy init/spin/shutdown of every node",
    "agv_msgs_py.node_diagnostics": "the /diagnostics publisher of a node",
    "agv_msgs_py.raw_topics": "raw subscriptions: rclpy's deserialize_message as the fallback",
    "agv_msgs_py.parameters": "ParameterDescriptor declarations and updates",
    "agv_msgs_py.mcap_io": "deserialize() of recorded messages with rclpy",
    "agv_slam.offline": "slam_offline writes messages",
    "agv_slam.mrclam_convert": "mrclam_to_mcap writes messages",
}
#: Modules outside the packages that must stay pure too.
EXTRA_CORES = ("bringup.closed_loop", "bringup.metrics")


def core_modules() -> list[str]:
    mods = []
    for pkg in PACKAGES:
        for f in sorted((REPO / pkg / pkg).glob("*.py")):
            if f.name == "__init__.py" or f.name.endswith("_node.py"):
                continue
            name = f"{pkg}.{f.stem}"
            if name not in ROS_ADAPTERS:
                mods.append(name)
    return mods


def _ros_modules_after_import(modules: list[str]) -> dict[str, list[str]]:
    """``module → ROS packages in sys.modules`` after importing it alone in a fresh interpreter."""
    code = (
        "import importlib, json, sys\n"
        f"mods = {modules!r}\n"
        "out = {}\n"
        "for m in mods:\n"
        "    before = set(sys.modules)\n"
        "    importlib.import_module(m)\n"
        f"    out[m] = sorted(x for x in sys.modules if x.split('.')[0] in {ROS_PACKAGES!r})\n"
        "print(json.dumps(out))\n")
    src = [str(REPO)] + [str(REPO / p) for p in PACKAGES]
    path = os.pathsep.join(p for p in [*src, os.environ.get("PYTHONPATH", "")] if p)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "PYTHONPATH": path}, cwd=REPO)
    assert res.returncode == 0, res.stderr[-3000:]
    import json

    return json.loads(res.stdout)  # type: ignore[no-any-return]


def test_every_core_module_imports_no_rclpy_or_messages() -> None:
    mods = [*core_modules(), *EXTRA_CORES]
    assert len(mods) > 40  # the packages' cores are found, not a hand-made list
    pulled = _ros_modules_after_import(mods)
    bad = {m: ros for m, ros in pulled.items() if ros}
    assert bad == {}, f"cores that pull in ROS: {bad}"


@pytest.mark.parametrize("module", sorted(ROS_ADAPTERS))
def test_each_named_ros_adapter_exists_and_talks_ros(module: str) -> None:
    """The adapter list cannot go stale: each entry is a module that does import ROS."""
    pkg, _, stem = module.partition(".")
    assert (REPO / pkg / pkg / f"{stem}.py").is_file(), f"{module} is gone: drop it"
    code = (f"import importlib, sys; importlib.import_module({module!r}); "
            f"print(any(x.split('.')[0] in {ROS_PACKAGES!r} for x in sys.modules))")
    src = [str(REPO / p) for p in PACKAGES]
    path = os.pathsep.join(p for p in [*src, os.environ.get("PYTHONPATH", "")] if p)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, env={**os.environ, "PYTHONPATH": path})
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "True", f"{module} imports no ROS: it is a core, drop it"
