"""Frozen-dataclass configurations, declared once: pure Python, no rclpy.

Design notes: ``docs/design.md`` (agv_msgs_py/agv_msgs_py/config.py).
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

from agv_msgs_py.errors import AgvMsgsError

T = TypeVar("T")


class ConfigError(AgvMsgsError, ValueError):
    """A configuration value is invalid; ``parameter`` names the offending parameter."""

    def __init__(self, parameter: str, reason: str) -> None:
        super().__init__(f"parameter '{parameter}': {reason}")
        self.parameter = parameter
        self.reason = reason


def param(
    default: Any,
    description: str,
    *,
    min: float | None = None,  # noqa: A002 - mirrors the descriptor's wording
    max: float | None = None,  # noqa: A002
    choices: tuple[Any, ...] | None = None,
    read_only: bool = False,
    allow_nan: bool = False,
) -> Any:
    """A dataclass field that is also a ROS parameter.

    ``min``/``max`` are inclusive; ``read_only`` parameters cannot change at run time;
    list-valued parameters are tuples (frozen), checked element-wise against min/max.
    """
    meta = {
        "description": description,
        "min": min,
        "max": max,
        "choices": choices,
        "read_only": read_only,
        "allow_nan": allow_nan,
    }
    if isinstance(default, list):
        default = tuple(default)
    return dataclasses.field(default=default, metadata=meta)


def field_types(cls: type) -> dict[str, Any]:
    """Resolved type annotations of a dataclass (works with ``from __future__``)."""
    return typing.get_type_hints(cls)


def sub_configs(cls: type) -> dict[str, type]:
    """Fields of a config dataclass that are config dataclasses themselves: name → class.

    Their parameters are named ``<field>.<parameter>`` (``robot.wheel_radius_m``).
    """
    types = field_types(cls)
    return {f.name: types[f.name] for f in dataclasses.fields(cls)  # type: ignore[arg-type]
            if isinstance(types[f.name], type) and dataclasses.is_dataclass(types[f.name])}


def parameter_fields(cls: type, prefix: str = "") -> list[tuple[str, Any, dataclasses.Field[Any]]]:
    """(parameter name, annotation, field) of every parameter of ``cls``, in field order.

    A sub-configuration's parameters take its place, named ``<prefix><field>.<parameter>``.
    """
    types = field_types(cls)
    subs = sub_configs(cls)
    out: list[tuple[str, Any, dataclasses.Field[Any]]] = []
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if f.name in subs:
            out += parameter_fields(subs[f.name], f"{prefix}{f.name}.")
        elif "description" in f.metadata:
            out.append((prefix + f.name, types[f.name], f))
    return out


def declared_names(cls: type) -> set[str]:
    """Fields of ``cls`` a parameter file may set: its parameters and its sub-configurations.

    A field without :func:`param` metadata is a constant of the code (tests may construct
    other values), not a parameter: a file that names it is refused as a typo would be.
    """
    subs = sub_configs(cls)
    return {f.name for f in dataclasses.fields(cls)  # type: ignore[arg-type]
            if f.name in subs or "description" in f.metadata}


def prefixed(exc: ConfigError, prefix: str) -> ConfigError:
    """``exc`` naming its parameter with ``prefix`` (a sub-configuration names its own fields)."""
    if not prefix or exc.parameter.startswith(prefix):
        return exc
    return ConfigError(prefix + exc.parameter, exc.reason)


def base_type(annotation: Any) -> tuple[type, bool]:
    """(element type, is_sequence) of a field annotation: float, int, bool, str or tuple of one."""
    origin = typing.get_origin(annotation)
    if origin in (tuple, list):
        args = [a for a in typing.get_args(annotation) if a is not Ellipsis]
        return (args[0] if args else float), True
    return annotation, False


def coerce_value(name: str, annotation: Any, value: Any) -> Any:
    """Convert a raw (YAML / ROS) value to the field's type or raise :class:`ConfigError`.

    Ints are accepted for floats (YAML ``1`` for ``1.0``); nothing else is converted.
    """
    elem, is_seq = base_type(annotation)

    def one(v: Any) -> Any:
        if elem is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(name, f"expected a number, got {type(v).__name__} {v!r}")
            return float(v)
        if elem is int:
            if isinstance(v, bool) or not isinstance(v, int):
                raise ConfigError(name, f"expected an integer, got {type(v).__name__} {v!r}")
            return int(v)
        if elem is bool:
            if not isinstance(v, bool):
                raise ConfigError(name, f"expected true/false, got {type(v).__name__} {v!r}")
            return v
        if elem is str:
            if not isinstance(v, str):
                raise ConfigError(name, f"expected a string, got {type(v).__name__} {v!r}")
            return v
        return v

    if is_seq:
        if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
            raise ConfigError(name, f"expected a list, got {type(value).__name__} {value!r}")
        return tuple(one(v) for v in value)
    return one(value)


def validate_fields(obj: Any) -> None:
    """Per-field checks from the :func:`param` metadata of a dataclass instance."""
    types = field_types(type(obj))
    for f in dataclasses.fields(obj):
        meta = f.metadata
        if "description" not in meta:
            continue
        value = getattr(obj, f.name)
        elem, is_seq = base_type(types[f.name])
        values = value if is_seq else (value,)
        coerced = coerce_value(f.name, types[f.name], value)
        if coerced != value or (is_seq and not isinstance(value, tuple)):
            object.__setattr__(obj, f.name, coerced)
            values = coerced if is_seq else (coerced,)
        for v in values:
            if elem in (float, int):
                if isinstance(v, float) and not math.isfinite(v):
                    if not (meta.get("allow_nan") and math.isnan(v)):
                        raise ConfigError(f.name, f"must be finite, got {v}")
                    continue
                lo, hi = meta.get("min"), meta.get("max")
                if lo is not None and v < lo:
                    raise ConfigError(f.name, f"{v} is below the minimum {lo}")
                if hi is not None and v > hi:
                    raise ConfigError(f.name, f"{v} is above the maximum {hi}")
        choices = meta.get("choices")
        if choices is not None:
            for v in values:
                if v not in choices:
                    raise ConfigError(f.name, f"{v!r} is not one of {list(choices)}")


def config_from_mapping(cls: type[T], values: Mapping[str, Any] | None, *,
                        strict: bool = True) -> T:
    """Build a config dataclass from a mapping (e.g. a YAML ``ros__parameters`` section).

    A sub-configuration takes dotted names (``robot.wheel_radius_m``), a nested mapping
    (``robot: {wheel_radius_m: 0.1}``, as in the YAML) or an instance. Unknown keys raise
    :class:`ConfigError` when ``strict`` (a typo must not pass silently).
    """
    types = field_types(cls)
    subs = sub_configs(cls)
    nested: dict[str, dict[str, Any]] = {name: {} for name in subs}
    flat: dict[str, Any] = {}
    for key, value in dict(values or {}).items():
        head, dot, tail = key.partition(".")
        if head in subs and dot:
            nested[head][tail] = value
        elif head in subs and isinstance(value, Mapping):
            nested[head].update(value)
        else:
            flat[key] = value
    known = declared_names(cls)
    unknown = sorted(set(flat) - known - {"use_sim_time"})
    if strict and unknown:
        raise ConfigError(unknown[0], f"unknown parameter for {cls.__name__}")
    kwargs = {k: v if k in subs else coerce_value(k, types[k], v)
              for k, v in flat.items() if k in known}
    for name, sub_values in nested.items():
        if sub_values:
            try:
                kwargs[name] = config_from_mapping(subs[name], sub_values, strict=strict)
            except ConfigError as exc:
                raise prefixed(exc, name + ".") from exc
    return cls(**kwargs)


def config_with(config: T, values: Mapping[str, Any]) -> T:
    """``config`` with the named parameters replaced (dotted names reach sub-configurations).

    Values are coerced as in :func:`config_from_mapping` and every check runs again;
    raises :class:`ConfigError` naming the parameter. Unknown names raise too.
    """
    cls = type(config)
    types = field_types(cls)
    subs = sub_configs(cls)
    known = declared_names(cls)
    nested: dict[str, dict[str, Any]] = {}
    changes: dict[str, Any] = {}
    for key, value in values.items():
        head, dot, tail = key.partition(".")
        if head in subs and dot:
            nested.setdefault(head, {})[tail] = value
        elif key in known and key not in subs:
            changes[key] = coerce_value(key, types[key], value)
        else:
            raise ConfigError(key, f"unknown parameter for {cls.__name__}")
    for name, sub_values in nested.items():
        try:
            changes[name] = config_with(getattr(config, name), sub_values)
        except ConfigError as exc:
            raise prefixed(exc, name + ".") from exc
    return dataclasses.replace(config, **changes)  # type: ignore[type-var]


def flatten_parameters(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested YAML maps → dotted ROS parameter names (``robot: {laser_frame}``, rcl's rule)."""
    out: dict[str, Any] = {}
    for k, v in params.items():
        if isinstance(v, Mapping):
            out.update(flatten_parameters(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


#: Sections of a ROS params YAML that apply to every node (rcl's wildcard).
WILDCARD_SECTIONS = ("/**", "**")
#: Prefix of a section key naming one node in any namespace (``/**/ekf_slam``).
ANY_NAMESPACE = "/**/"


def ros_parameters_section(yaml_doc: Mapping[str, Any], node_name: str) -> dict[str, Any]:
    """The parameters ``node_name`` receives from a ROS params YAML document, dotted names.

    Accepts ``/**/node_name:`` (the shipped files' key: the node in any namespace),
    ``node_name:``, ``/node_name:`` and the ``/**:`` wildcard (merged, the node's own
    section winning), as rcl does for the common cases; nested maps are flattened to
    dotted names as rcl does.
    """
    out: dict[str, Any] = {}
    for key in (*WILDCARD_SECTIONS, ANY_NAMESPACE + node_name, node_name, "/" + node_name):
        sec = yaml_doc.get(key)
        if isinstance(sec, Mapping):
            out.update(flatten_parameters(sec.get("ros__parameters", {}) or {}))
    return out


def load_ros_parameters(path: str, node_name: str) -> dict[str, Any]:
    """Read ``node_name``'s parameters from a ROS params YAML file."""
    import yaml  # local import: only the offline tools need it

    with open(path, encoding="utf-8") as fh:
        doc = yaml.safe_load(fh) or {}
    if not isinstance(doc, Mapping):
        raise ConfigError("params_file", f"{path} is not a ROS parameters YAML mapping")
    return ros_parameters_section(doc, node_name)
