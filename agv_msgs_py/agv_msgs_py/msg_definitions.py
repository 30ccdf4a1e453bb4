"""Complete ``ros2msg`` message definitions generated from the rclpy message classes.

rosbag2 stores, for every topic type, the full ``.msg`` text of the type followed by
each dependency (recursively), separated by a line of 80 ``=`` and ``MSG: pkg/msg/Type``
(rosbag2 ``docs/message_definition_encoding.md``). This machine has no rosidl_runtime_py,
so the text is rebuilt from the generated Python classes instead of copied from files:

* fields and their types from ``get_fields_and_field_types()`` (names, in order) and
  ``SLOT_TYPES`` (the ``rosidl_parser.definition`` types: basic, string, nested,
  array, bounded / unbounded sequence), IDL names mapped back to ``.msg`` names
  (``double`` → ``float64``, ``octet`` → ``byte``, ``sequence<float>`` → ``float32[]``);
* constants from the message metaclass (``_Metaclass_<Name>__constants``, the dict
  rclpy exposes as uppercase class attributes). Their declared type is not
  introspectable: it is read from an installed ``.msg`` file when one is found next to
  the package (``<prefix>/share/<pkg>/msg/<Type>.msg``), otherwise inferred from the
  value (``int`` → ``int32``/``int64``, ``float`` → ``float64``, ``bool``, ``string``).

Comments and field default values are not reproduced (decoders do not need them).
"""

from __future__ import annotations

import functools
import os
import re
import sys
from collections.abc import Iterator
from typing import Any

from rosidl_parser import definition as idl

SEPARATOR = "=" * 80

#: IDL basic type name → ``.msg`` primitive name.
_IDL_TO_MSG = {
    "boolean": "bool",
    "octet": "byte",
    "char": "char",
    "wchar": "wchar",
    "float": "float32",
    "double": "float64",
    "long double": "float128",
    "int8": "int8",
    "uint8": "uint8",
    "int16": "int16",
    "uint16": "uint16",
    "int32": "int32",
    "uint32": "uint32",
    "int64": "int64",
    "uint64": "uint64",
}


class MessageDefinitionError(TypeError):
    """A class is not a generated rclpy message class, or a field type is unknown."""


def type_name_of(cls: type) -> str:
    """``pkg/msg/Type`` of a generated message class (from its module path)."""
    parts = cls.__module__.split(".")
    if len(parts) < 2 or not hasattr(cls, "get_fields_and_field_types"):
        raise MessageDefinitionError(f"{cls!r} is not a generated ROS message class")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}"


def _nested_class(t: idl.NamespacedType) -> type:
    import importlib

    module = importlib.import_module(".".join(t.namespaces))
    try:
        return getattr(module, t.name)  # type: ignore[no-any-return]
    except AttributeError as exc:
        raise MessageDefinitionError(f"no class {t.name} in {module.__name__}") from exc


def msg_type_text(t: Any) -> str:
    """``.msg`` spelling of one ``rosidl_parser.definition`` field type."""
    if isinstance(t, idl.BasicType):
        try:
            return _IDL_TO_MSG[t.typename]
        except KeyError as exc:
            raise MessageDefinitionError(f"unknown basic type {t.typename!r}") from exc
    if isinstance(t, idl.BoundedString):
        return f"string<={t.maximum_size}"
    if isinstance(t, idl.UnboundedString):
        return "string"
    if isinstance(t, idl.BoundedWString):
        return f"wstring<={t.maximum_size}"
    if isinstance(t, idl.UnboundedWString):
        return "wstring"
    if isinstance(t, idl.NamespacedType):
        # Field types are written ``pkg/Type`` as in .msg files; ``MSG:`` lines use pkg/msg/Type.
        return f"{t.namespaces[0]}/{t.name}"
    if isinstance(t, idl.Array):
        return f"{msg_type_text(t.value_type)}[{t.size}]"
    if isinstance(t, idl.BoundedSequence):
        return f"{msg_type_text(t.value_type)}[<={t.maximum_size}]"
    if isinstance(t, idl.UnboundedSequence):
        return f"{msg_type_text(t.value_type)}[]"
    raise MessageDefinitionError(f"unsupported field type {type(t).__name__}")


def _nested_types(t: Any) -> Iterator[idl.NamespacedType]:
    if isinstance(t, idl.NamespacedType):
        yield t
    elif isinstance(t, idl.AbstractNestedType):
        yield from _nested_types(t.value_type)


def constants_of(cls: type) -> dict[str, Any]:
    """Message constants (name → value) in declaration order, from rclpy's metaclass."""
    meta = type(cls)
    consts = getattr(meta, f"_{meta.__name__}__constants", None)
    return dict(consts) if isinstance(consts, dict) else {}


def _share_dirs() -> list[str]:
    dirs = [os.path.join(sys.prefix, "share")]
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            dirs.append(os.path.join(prefix, "share"))
    return dirs


@functools.cache
def _declared_constant_types(type_name: str) -> dict[str, str]:
    """Constant name → declared type from an installed ``.msg`` file, if one exists."""
    pkg, sub, name = type_name.split("/")
    for share in _share_dirs():
        path = os.path.join(share, pkg, sub, name + ".msg")
        if os.path.isfile(path):
            out: dict[str, str] = {}
            pattern = re.compile(r"^\s*([A-Za-z0-9_/<=\[\]]+)\s+([A-Z][A-Z0-9_]*)\s*=")
            with open(path, encoding="utf-8", errors="replace") as fh:
                for line in fh:
                    m = pattern.match(line)
                    if m:
                        out[m.group(2)] = m.group(1)
            return out
    return {}


def _inferred_constant_type(value: Any) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int32" if -(2**31) <= value < 2**31 else "int64"
    if isinstance(value, float):
        return "float64"
    return "string"


def _constant_value_text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def own_definition(cls: type) -> str:
    """The ``.msg`` text of one type (constants, then fields), without dependencies."""
    type_name = type_name_of(cls)
    lines = []
    declared = _declared_constant_types(type_name)
    for cname, value in constants_of(cls).items():
        ctype = declared.get(cname) or _inferred_constant_type(value)
        lines.append(f"{ctype} {cname}={_constant_value_text(value)}")
    names = list(cls.get_fields_and_field_types())  # type: ignore[attr-defined]
    slot_types = list(cls.SLOT_TYPES)  # type: ignore[attr-defined]
    if len(names) != len(slot_types):
        raise MessageDefinitionError(f"{type_name}: field names and SLOT_TYPES disagree")
    for fname, ftype in zip(names, slot_types, strict=True):
        lines.append(f"{msg_type_text(ftype)} {fname}")
    return "\n".join(lines) + ("\n" if lines else "")


def dependencies_of(cls: type) -> list[type]:
    """Every nested message class ``cls`` depends on, depth-first, each once."""
    seen: dict[str, type] = {}

    def visit(c: type) -> None:
        for ftype in c.SLOT_TYPES:  # type: ignore[attr-defined]
            for nt in _nested_types(ftype):
                dep = _nested_class(nt)
                name = type_name_of(dep)
                if name not in seen:
                    seen[name] = dep
                    visit(dep)

    visit(cls)
    return list(seen.values())


@functools.cache
def message_definition(cls: type) -> str:
    """Complete ``ros2msg`` definition of ``cls`` as rosbag2 stores it in an MCAP schema."""
    parts = [own_definition(cls)]
    for dep in dependencies_of(cls):
        parts.append(f"{SEPARATOR}\nMSG: {type_name_of(dep)}\n{own_definition(dep)}")
    return "".join(p if p.endswith("\n") or not p else p + "\n" for p in parts)
