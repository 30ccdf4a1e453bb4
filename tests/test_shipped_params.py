"""Every shipped params YAML against the config dataclasses its nodes declare (no DDS).

A key no node declares would be ignored (rcl takes any name): a typo, or a parameter that has
gone. Each package's own file (``<pkg>/config/<node>.yaml``) is the node's reference: it lists
every parameter the node declares, with the default the dataclass has.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from agv_msgs_py.config import (
    ANY_NAMESPACE,
    WILDCARD_SECTIONS,
    config_from_mapping,
    flatten_parameters,
    parameter_fields,
)

REPO_ROOT = Path(__file__).resolve().parents[1]


def _node_configs() -> dict[str, type]:
    """Node name → the config dataclass it declares (sub-configurations included)."""
    from agv_control.tracker_core import TrackerConfig
    from agv_hw_sim.live_view_core import LiveViewConfig
    from agv_hw_sim.play_core import PlayConfig
    from agv_hw_sim.record_core import RecordConfig
    from agv_hw_sim.sim_core import SimConfig
    from agv_msgs_py.urdf import RobotStateConfig
    from agv_slam.detector_base import DetectorConfig
    from agv_slam.slam_config import SlamConfig

    return {"record": RecordConfig, "play": PlayConfig, "agv_sim": SimConfig,
            "robot_state": RobotStateConfig, "landmark_detector": DetectorConfig,
            "ekf_slam": SlamConfig, "backstepping_tracker": TrackerConfig,
            "live_view": LiveViewConfig}


#: The reference file of each node: every parameter, at its default.
REFERENCE_FILES = {
    "ekf_slam": "agv_slam/config/ekf_slam.yaml",
    "landmark_detector": "agv_slam/config/landmark_detector.yaml",
    "backstepping_tracker": "agv_control/config/backstepping_tracker.yaml",
    "agv_sim": "agv_hw_sim/config/agv_sim.yaml",
    "record": "agv_hw_sim/config/record.yaml",
    "play": "agv_hw_sim/config/play.yaml",
}

#: Parameters a reference file cannot list at their default: an empty array has no type in a
#: ROS params file (rcl refuses ``[]``).
UNWRITABLE = {"backstepping_tracker": {"waypoints"}}
#: Values a section needs to build although its file leaves them to the command line.
GIVEN_AT_RUN = {"play": {"input": "a.mcap"}}

SHIPPED = sorted(p.relative_to(REPO_ROOT).as_posix() for p in [
    *REPO_ROOT.glob("agv_*/config/*.yaml"), *REPO_ROOT.glob("bringup/*.yaml")])


def _sections(path: str) -> dict[str, dict[str, Any]]:
    """Node name (or ``**`` for the wildcard) → its ``ros__parameters``, dotted names."""
    doc = yaml.safe_load((REPO_ROOT / path).read_text(encoding="utf-8")) or {}
    out: dict[str, dict[str, Any]] = {}
    for key, sec in doc.items():
        name = "**" if key in WILDCARD_SECTIONS else key.removeprefix(ANY_NAMESPACE).lstrip("/")
        out[name] = flatten_parameters((sec or {}).get("ros__parameters", {}) or {})
    return out


def test_the_shipped_files_are_found() -> None:
    assert {"agv_slam/config/ekf_slam.yaml", "agv_slam/config/mrclam.yaml",
            "bringup/stack.yaml", "bringup/stack_hard.yaml"} <= set(SHIPPED)


@pytest.mark.parametrize("path", SHIPPED)
def test_every_key_of_a_shipped_file_is_a_declared_parameter(path: str) -> None:
    configs = _node_configs()
    declared: set[str] = set()
    for node, params in _sections(path).items():
        if node == "**":
            continue
        assert node in configs, f"{path}: section {node!r} is no node of the stack"
        params = {k: v for k, v in params.items() if k != "use_sim_time"}
        given = {k: v for k, v in GIVEN_AT_RUN.get(node, {}).items() if not params.get(k)}
        config_from_mapping(configs[node], {**params, **given}, strict=True)  # names the key
        declared |= {name for name, _, _ in parameter_fields(configs[node])}
    wildcard = _sections(path).get("**", {})
    every = set().union(*({n for n, _, _ in parameter_fields(c)} for c in configs.values()))
    assert set(wildcard) <= every, f"{path}: /** keys no node declares: " \
                                   f"{sorted(set(wildcard) - every)}"


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) or isinstance(b, float):
        return math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=1e-15)
    return bool(a == b)


def _default(cls: type, name: str) -> Any:
    """The declared default of parameter ``name`` (``section.field``) of ``cls``."""
    head, _, rest = name.partition(".")
    f = next(f for f in dataclasses.fields(cls) if f.name == head)  # type: ignore[arg-type]
    if rest:
        return _default(f.default_factory().__class__, rest)  # type: ignore[misc]
    return f.default


@pytest.mark.parametrize("node", sorted(REFERENCE_FILES))
def test_a_package_file_lists_every_parameter_of_its_node_at_its_default(node: str) -> None:
    cls = _node_configs()[node]
    params = _sections(REFERENCE_FILES[node])[node]
    names = [name for name, _, _ in parameter_fields(cls)]
    missing = [n for n in names if n not in params and n not in UNWRITABLE.get(node, set())]
    assert not missing, f"{REFERENCE_FILES[node]} lacks {missing}"
    for name in (n for n in names if n in params):
        assert _same(params[name], _default(cls, name)), (name, params[name])


def test_the_constants_of_the_slam_config_are_not_parameters() -> None:
    """A field without parameter metadata is the code's: a file may not set it."""
    from agv_msgs_py.config import ConfigError
    from agv_slam.slam_config import SlamConfig

    declared = {name for name, _, _ in parameter_fields(SlamConfig)}
    assert "joseph_update" not in declared and "landmarks.confirm_log_odds" not in declared
    for key in ("joseph_update", "landmarks.confirm_log_odds", "consistency.nis_window",
                "compressed.switch_distance_m", "association.new_landmark_chi2"):
        with pytest.raises(ConfigError, match=key.split(".")[-1]):
            config_from_mapping(SlamConfig, {key: 1})


def test_ekf_slam_has_at_most_its_budget_of_parameters() -> None:
    """The ``ekf_slam`` parameters of its own, beside the shared ``robot.*`` and
    ``diagnostics.*`` sections every node declares (docs/parameters.md)."""
    from agv_slam.slam_config import SlamConfig

    own = [n for n, _, _ in parameter_fields(SlamConfig)
           if not n.startswith(("robot.", "diagnostics."))]
    sections = {n.split(".")[0] for n in own if "." in n}
    assert sections == {"noise", "association", "landmarks", "map", "timing", "consistency",
                        "outputs", "smoother"}
    assert len(own) <= 35, own
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    assert f"`ekf_slam` has {len(own)} of its own" in readme  # the README's count is this one
