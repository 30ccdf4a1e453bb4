"""Which parameter overrides a node was given that it does not declare: pure, no rclpy.

rclpy (``allow_undeclared_parameters`` false) silently ignores an override nobody declares,
so ``-p whel_radius_m:=0.2`` or a typo in a params YAML would pass. This module reads the
``--ros-args`` of a process (``-p``, ``--params-file``) and classifies where each name came
from: a name given for this node (``-p``, ``-p <node>:name``, a params-file section naming
the node) must be declared; a name from a wildcard section (``/**``, ``*``) may be meant for
another node, and is refused only when it falls in a group this node declares (``robot.*``).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from agv_msgs_py.config import ConfigError, flatten_parameters

#: Parameters every rclpy node may be given without declaring them itself.
BUILTIN_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})
#: Prefixes of parameters rclpy handles itself (QoS overrides of publishers/subscriptions).
BUILTIN_PREFIXES = ("qos_overrides.",)
#: --ros-args flags that take one value (besides -p/--param and --params-file).
_FLAGS_WITH_VALUE = frozenset({"-r", "--remap", "-e", "--enclave", "--log-level",
                               "--log-file-name"})


_process_argv: list[str] | None = None


def register_process_arguments(argv: Sequence[str]) -> None:
    """The arguments the process gave ``rclpy.init`` (``run_node`` registers them)."""
    global _process_argv
    _process_argv = list(argv)


def process_arguments() -> list[str]:
    """The registered arguments, else ``sys.argv``."""
    import sys

    return list(_process_argv) if _process_argv is not None else list(sys.argv)


class UnknownParametersError(ConfigError):
    """Overrides a node does not declare (typos): ``parameters`` names them all."""

    def __init__(self, node: str, parameters: Sequence[str]) -> None:
        names = ", ".join(f"'{p}'" for p in parameters)
        reason = (f"unknown parameter{'s' if len(parameters) > 1 else ''} for {node} "
                  "(not declared by this node; --help lists its parameters)")
        super().__init__(parameters[0], reason)
        self.parameters = list(parameters)
        self.args = (f"parameter{'s' if len(parameters) > 1 else ''} {names}: {reason}",)

    def __str__(self) -> str:
        return str(self.args[0])


@dataclass
class OverrideSources:
    """Parameter names a process was given, by where they came from."""

    #: ``-p [node:]name:=value``: (node pattern or None for every node, name).
    cli: list[tuple[str | None, str]] = field(default_factory=list)
    #: Params files, in order.
    params_files: list[str] = field(default_factory=list)


def ros_argument_sources(argv: Sequence[str]) -> OverrideSources:
    """``-p`` assignments and ``--params-file`` paths of every ``--ros-args`` block of ``argv``."""
    out = OverrideSources()
    in_ros = False
    it = iter(argv)
    for arg in it:
        if arg == "--ros-args":
            in_ros = True
            continue
        if not in_ros:
            continue
        if arg == "--":
            in_ros = False
        elif arg in ("-p", "--param"):
            assignment = next(it, "")
            lhs = assignment.split(":=", 1)[0]
            node, colon, name = lhs.rpartition(":")
            out.cli.append((node if colon else None, name))
        elif arg == "--params-file":
            path = next(it, "")
            if path:
                out.params_files.append(path)
        elif arg in _FLAGS_WITH_VALUE:
            next(it, None)
    return out


def _pattern_regex(pattern: str) -> re.Pattern[str]:
    """rcl's node-name wildcards: ``*`` = one token, ``**`` = any number of tokens."""
    if not pattern.startswith("/"):
        pattern = "/" + pattern
    parts = []
    for token in pattern.strip("/").split("/"):
        if token == "**":
            parts.append("(?:/[^/]+)*")
        else:
            parts.append("/" + re.escape(token).replace(r"\*", "[^/]+"))
    return re.compile("".join(parts) + "$")


def node_pattern_matches(pattern: str, node_fqn: str) -> bool:
    """True when a params-file section or a ``-p node:`` scope applies to ``node_fqn``
    (rcl adds a leading '/' to a bare name and compares it with the fully qualified name)."""
    return _pattern_regex(pattern).match(node_fqn) is not None


def params_file_sections(doc: Mapping[str, Any], prefix: str = "") -> list[tuple[str, list[str]]]:
    """(node pattern, dotted parameter names) of every ``ros__parameters`` block of a params
    YAML document; nested maps without ``ros__parameters`` are namespace levels."""
    out: list[tuple[str, list[str]]] = []
    for key, value in doc.items():
        if not isinstance(value, Mapping):
            continue
        path = f"{prefix}/{str(key).strip('/')}" if prefix else str(key)
        params = value.get("ros__parameters")
        if isinstance(params, Mapping):
            out.append((path, sorted(flatten_parameters(params))))
        rest = {k: v for k, v in value.items() if k != "ros__parameters"}
        out += params_file_sections(rest, path)
    return out


def is_builtin(name: str) -> bool:
    """Parameters rclpy itself handles (``use_sim_time``, ``qos_overrides.*``)."""
    return name in BUILTIN_PARAMETERS or name.startswith(BUILTIN_PREFIXES)


def _names_any_node(pattern: str) -> bool:
    """True for a section whose node-name token is a wildcard (``/**``, ``/agv1/*``);
    ``/**/ekf_slam`` names one node (in any namespace)."""
    return "*" in pattern.rstrip("/").rpartition("/")[2]


def _group(name: str) -> str:
    return name.rpartition(".")[0]


def unknown_overrides(node_fqn: str, declared: Iterable[str], overridden: Iterable[str],
                      sources: OverrideSources,
                      read_params_file: Callable[[str], Mapping[str, Any]]) -> list[str]:
    """Names among ``overridden`` (what rcl applied to the node) the node must refuse.

    Refused: a name the node does not declare that was given for it (``-p``, a section
    naming it), or that came from a wildcard section in a group the node declares
    (``robot.whel_radius_m`` where the node has ``robot.*``). Tolerated: a wildcard
    section's name in a group the node does not use (another node's key).
    """
    declared_set = set(declared)
    groups = {_group(n) for n in declared_set if "." in n}
    candidates = sorted({n for n in overridden if n not in declared_set and not is_builtin(n)})
    if not candidates:
        return []
    specific: set[str] = set()
    shared: set[str] = set()
    for scope, name in sources.cli:
        if scope is None or node_pattern_matches(scope, node_fqn):
            specific.add(name)
    for path in sources.params_files:
        for pattern, names in params_file_sections(read_params_file(path)):
            if not node_pattern_matches(pattern, node_fqn):
                continue
            (shared if _names_any_node(pattern) else specific).update(names)
    refused = []
    for name in candidates:
        if name in specific or name not in shared or _group(name) in groups:
            refused.append(name)
    return refused


def missing_section(node_fqn: str, sources: OverrideSources,
                    read_params_file: Callable[[str], Mapping[str, Any]]) -> str | None:
    """Why the params files given to ``node_fqn`` do not reach it, or None.

    A plain ``ekf_slam:`` key is ``/ekf_slam`` to rcl and applies only in the root
    namespace: the same file given to ``/agv1/ekf_slam`` is silently not applied, but for its
    wildcard section. Named: a section for this node's name that names another namespace
    (with the key that applies everywhere), or files none of whose sections applies at all.
    A file of wildcard sections alone (``/**``: robot.* for every node) reaches every node.
    """
    if not sources.params_files:
        return None
    name = node_fqn.rstrip("/").rpartition("/")[2]
    near: list[str] = []
    applies = named = False
    for path in sources.params_files:
        for pattern, _ in params_file_sections(read_params_file(path)):
            if node_pattern_matches(pattern, node_fqn):
                applies = True
                named = named or not _names_any_node(pattern)
            elif pattern.rstrip("/").rpartition("/")[2] == name:
                near.append(f"'{pattern}' ({path})")
    files = ", ".join(sources.params_files)
    if near and not named:
        return (f"no section of {files} applies to {node_fqn}: {', '.join(near)} names another "
                f"namespace; key it '/**/{name}' to apply in any namespace")
    if not applies:
        return f"no section of {files} applies to {node_fqn} (key '/**/{name}'): running on defaults"
    return None


def read_yaml_file(path: str) -> Mapping[str, Any]:
    """A params YAML document (``{}`` when empty or not a mapping: rcl refused it already)."""
    import yaml  # local import: only the start-up check needs it

    with open(path, encoding="utf-8") as fh:
        doc = yaml.safe_load(fh) or {}
    return doc if isinstance(doc, Mapping) else {}
