"""ROS parameters from a config dataclass: declared once, validated always.

Design notes: ``docs/design.md`` (agv_msgs_py/agv_msgs_py/parameters.py).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any, Generic, TypeVar

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterUninitializedException,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from agv_msgs_py.config import (
    ConfigError,
    base_type,
    coerce_value,
    config_with,
    field_types,
    parameter_fields,
    prefixed,
    sub_configs,
)
from agv_msgs_py.param_overrides import (
    UnknownParametersError,
    missing_section,
    process_arguments,
    read_yaml_file,
    ros_argument_sources,
    unknown_overrides,
)

T = TypeVar("T")

_SCALAR_TYPES = {
    float: ParameterType.PARAMETER_DOUBLE,
    int: ParameterType.PARAMETER_INTEGER,
    bool: ParameterType.PARAMETER_BOOL,
    str: ParameterType.PARAMETER_STRING,
}
_ARRAY_TYPES = {
    float: ParameterType.PARAMETER_DOUBLE_ARRAY,
    int: ParameterType.PARAMETER_INTEGER_ARRAY,
    bool: ParameterType.PARAMETER_BOOL_ARRAY,
    str: ParameterType.PARAMETER_STRING_ARRAY,
}
_EMPTY_ARRAY_TYPES = {
    float: Parameter.Type.DOUBLE_ARRAY,
    int: Parameter.Type.INTEGER_ARRAY,
    bool: Parameter.Type.BOOL_ARRAY,
    str: Parameter.Type.STRING_ARRAY,
}


def descriptor_for(name: str, annotation: Any, meta: dict[str, Any]) -> ParameterDescriptor:
    """ParameterDescriptor from a field's annotation and :func:`param` metadata."""
    elem, is_seq = base_type(annotation)
    lo, hi = meta.get("min"), meta.get("max")
    desc = meta.get("description", "")
    choices = meta.get("choices")
    constraints = []
    if lo is not None or hi is not None:
        constraints.append(f"range [{lo if lo is not None else '-inf'}, "
                           f"{hi if hi is not None else 'inf'}]")
    if choices is not None:
        constraints.append("one of " + ", ".join(map(str, choices)))
    d = ParameterDescriptor(
        name=name,
        type=(_ARRAY_TYPES if is_seq else _SCALAR_TYPES).get(elem, ParameterType.PARAMETER_NOT_SET),
        description=desc,
        additional_constraints="; ".join(constraints),
        read_only=bool(meta.get("read_only", False)),
        # Types are checked by coerce_value so that YAML ints are accepted for doubles
        # and a wrong type is reported with the parameter's name.
        dynamic_typing=True,
    )
    if not is_seq and elem is float and lo is not None and hi is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    if not is_seq and elem is int and lo is not None and hi is not None:
        d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
    return d


def declare_config(node: Node, cls: type[T], prefix: str = "") -> T:
    """Declare every field of ``cls`` as a parameter of ``node`` and load the config.

    A sub-configuration (a field that is a config dataclass) is declared with the prefix
    ``<field>.``. Raises :class:`ConfigError` (naming the parameter) on a wrong type, a
    value out of range or a failed cross-parameter check.
    """
    types = field_types(cls)
    subs = sub_configs(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if f.name in subs:
            kwargs[f.name] = declare_config(node, subs[f.name], f"{prefix}{f.name}.")
            continue
        if "description" not in f.metadata:
            continue
        pname = prefix + f.name
        descriptor = descriptor_for(pname, types[f.name], dict(f.metadata))
        default = f.default
        elem, is_seq = base_type(types[f.name])
        try:
            if is_seq and len(default) == 0:
                # An empty list has no type of its own: declare it statically typed.
                descriptor.dynamic_typing = False
                p = node.declare_parameter(pname, _EMPTY_ARRAY_TYPES[elem], descriptor)
            else:
                p = node.declare_parameter(pname, list(default) if is_seq else default, descriptor)
            try:
                value = p.value
            except ParameterUninitializedException:
                value = default
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            raise ConfigError(pname, str(exc)) from exc
        if value is None:
            value = default
        kwargs[f.name] = coerce_value(pname, types[f.name], value)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise prefixed(exc, prefix) from exc


def refuse_unknown_parameters(node: Node, argv: list[str] | None = None) -> None:
    """Raise :class:`UnknownParametersError` for overrides ``node`` does not declare.

    rclpy keeps every override rcl found for the node (``-p``, its params-file sections,
    wildcard sections) in ``_parameter_overrides`` and ignores those never declared;
    :func:`agv_msgs_py.param_overrides.unknown_overrides` decides which to refuse.
    """
    overridden = list(getattr(node, "_parameter_overrides", {}))
    declared = list(node.list_parameters([], 0).names)
    sources = ros_argument_sources(argv if argv is not None else process_arguments())
    read = functools.cache(read_yaml_file)  # each params file parsed once for both checks
    unknown = unknown_overrides(node.get_fully_qualified_name(), declared, overridden,
                                sources, read)
    if unknown:
        raise UnknownParametersError(node.get_name(), unknown)
    reason = missing_section(node.get_fully_qualified_name(), sources, read)
    if reason is not None:
        node.get_logger().warning(f"[params_file] {reason}")


class ConfigBinding(Generic[T]):
    """Holds a node's current config and validates run-time parameter updates.

    Sub-configurations are declared and updated with their prefix (``robot.*``); an
    update builds the whole candidate config, so every cross-parameter check runs.
    ``on_change(new_config)`` is called after an update passed validation. The node's
    parameters are all declared here: an override it was given for a name it does not
    declare refuses the start (:func:`refuse_unknown_parameters`).
    """

    def __init__(self, node: Node, cls: type[T], prefix: str = "",
                 on_change: Callable[[T], None] | None = None) -> None:
        self._node = node
        self._cls = cls
        self._prefix = prefix
        self._names = {name for name, _, _ in parameter_fields(cls, prefix)}
        self.config: T = declare_config(node, cls, prefix)
        refuse_unknown_parameters(node)
        self._on_change = on_change
        node.add_on_set_parameters_callback(self._on_set)

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        changes = {p.name[len(self._prefix):]: p.value for p in params if p.name in self._names}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            candidate = config_with(self.config, changes)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(prefixed(exc, self._prefix)))
        except (TypeError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=f"rejected: {exc}")
        self.config = candidate
        if self._on_change is not None:
            self._on_change(candidate)
        return SetParametersResult(successful=True)
