"""World description: rods (circles) and walls/boxes (line segments), from YAML.

Pure Python + numpy. A world file is a mapping::

    name: my_hall
    rod_diameter_m: 0.05          # default for rods given as [x, y]
    rods:                         # landmark rods: [x, y] or [x, y, diameter] [m]
      - [3.0, -5.0]
    walls:                        # polylines [[x, y], ...]; closed: true joins last→first
      - {points: [[-10, -6], [10, -6], [10, 6], [-10, 6]], closed: true}
    boxes:                        # rectangles -> 4 segments
      - {center: [0.0, 0.0], size: [1.6, 0.8], yaw: 0.0}
    segments:                     # raw segments [x1, y1, x2, y2]
      - [0, 0, 1, 0]

All coordinates are in the ``map`` frame [m], yaw [rad].
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from agv_hw_sim.errors import AgvHwSimError
from agv_msgs_py.robot import ROD_DIAMETER_M

FloatArray = npt.NDArray[np.float64]

DEFAULT_WORLD_RESOURCE = "default_world.yaml"


class WorldError(AgvHwSimError, ValueError):
    """A world file is missing, malformed or geometrically invalid."""


def _empty(cols: int) -> FloatArray:
    return np.zeros((0, cols))


@dataclass(frozen=True)
class World:
    """Static 2-D world: rods as circles and walls/boxes as segments (map frame)."""

    rods: FloatArray = field(default_factory=lambda: _empty(3))  # (N, 3) x, y, diameter [m]
    segments: FloatArray = field(default_factory=lambda: _empty(4))  # (M, 4) x1, y1, x2, y2 [m]
    name: str = "world"

    def __post_init__(self) -> None:
        rods = np.asarray(self.rods, dtype=float).reshape(-1, 3)
        segs = np.asarray(self.segments, dtype=float).reshape(-1, 4)
        if not np.all(np.isfinite(rods)) or not np.all(np.isfinite(segs)):
            raise WorldError(f"world '{self.name}': coordinates must be finite")
        if np.any(rods[:, 2] <= 0.0):
            raise WorldError(f"world '{self.name}': rod diameters must be > 0")
        lengths = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
        if np.any(lengths <= 0.0):
            raise WorldError(f"world '{self.name}': zero-length segment")
        rods.setflags(write=False)
        segs.setflags(write=False)
        object.__setattr__(self, "rods", rods)
        object.__setattr__(self, "segments", segs)

    @property
    def rod_positions(self) -> FloatArray:
        """(N, 2) rod centres [m]."""
        return self.rods[:, :2]

    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) over all rods and segments [m]."""
        xs = np.concatenate([self.rods[:, 0], self.segments[:, 0], self.segments[:, 2]])
        ys = np.concatenate([self.rods[:, 1], self.segments[:, 1], self.segments[:, 3]])
        if xs.size == 0:
            return (0.0, 0.0, 0.0, 0.0)
        return (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))


def box_segments(cx: float, cy: float, size_x: float, size_y: float,
                 yaw: float = 0.0) -> FloatArray:
    """The four edges (4, 4) of a rectangle centred at (cx, cy), rotated by ``yaw``."""
    hx, hy = 0.5 * size_x, 0.5 * size_y
    c, s = math.cos(yaw), math.sin(yaw)
    corners = [(cx + c * px - s * py, cy + s * px + c * py)
               for px, py in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))]
    return np.array([[*corners[i], *corners[(i + 1) % 4]] for i in range(4)])


def polyline_segments(points: npt.ArrayLike, closed: bool = False) -> FloatArray:
    """Segments (K, 4) joining consecutive points (and last→first when ``closed``)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if closed and len(pts) > 2:
        pts = np.vstack([pts, pts[:1]])
    return np.hstack([pts[:-1], pts[1:]]) if len(pts) > 1 else _empty(4)


def _number_list(value: Any, n_allowed: tuple[int, ...], what: str) -> list[float]:
    if not isinstance(value, (list, tuple)) or len(value) not in n_allowed:
        raise WorldError(f"{what}: expected a list of {' or '.join(map(str, n_allowed))} "
                         f"numbers, got {value!r}")
    try:
        return [float(v) for v in value]
    except (TypeError, ValueError):
        raise WorldError(f"{what}: non-numeric entry in {value!r}") from None


def world_from_mapping(doc: Mapping[str, Any], default_name: str = "world") -> World:
    """Build a :class:`World` from a parsed YAML mapping (format in the module docstring)."""
    if not isinstance(doc, Mapping):
        raise WorldError("world description must be a mapping")
    known = {"name", "rod_diameter_m", "rods", "walls", "boxes", "segments", "description"}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise WorldError(f"unknown world key '{unknown[0]}' (known: {sorted(known)})")
    name = str(doc.get("name", default_name))
    rod_d = float(doc.get("rod_diameter_m", ROD_DIAMETER_M))
    rods = []
    for i, r in enumerate(doc.get("rods") or []):
        vals = _number_list(r, (2, 3), f"rods[{i}]")
        rods.append(vals if len(vals) == 3 else [*vals, rod_d])
    segs: list[FloatArray] = []
    for i, w in enumerate(doc.get("walls") or []):
        if isinstance(w, Mapping):
            pts, closed = w.get("points"), bool(w.get("closed", False))
        else:
            pts, closed = w, False
        pts_list = [_number_list(p, (2,), f"walls[{i}] point") for p in (pts or [])]
        if len(pts_list) < 2:
            raise WorldError(f"walls[{i}]: a wall needs at least 2 points")
        segs.append(polyline_segments(pts_list, closed))
    for i, b in enumerate(doc.get("boxes") or []):
        if not isinstance(b, Mapping):
            raise WorldError(f"boxes[{i}]: expected a mapping with center, size, yaw")
        cx, cy = _number_list(b.get("center"), (2,), f"boxes[{i}].center")
        sx, sy = _number_list(b.get("size"), (2,), f"boxes[{i}].size")
        if sx <= 0.0 or sy <= 0.0:
            raise WorldError(f"boxes[{i}].size must be > 0, got {[sx, sy]}")
        segs.append(box_segments(cx, cy, sx, sy, float(b.get("yaw", 0.0))))
    for i, s in enumerate(doc.get("segments") or []):
        segs.append(np.array([_number_list(s, (4,), f"segments[{i}]")]))
    return World(
        rods=np.array(rods, dtype=float).reshape(-1, 3),
        segments=np.vstack(segs) if segs else _empty(4),
        name=name,
    )


def load_world(path: str | Path) -> World:
    """Load a world YAML file; raises :class:`WorldError` with the path on any problem."""
    import yaml  # local import: keeps the numeric cores importable without PyYAML

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise WorldError(f"cannot read world file {p}: {exc.strerror or exc}") from exc
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise WorldError(f"world file {p} is not valid YAML: {exc}") from exc
    try:
        return world_from_mapping(doc or {}, default_name=p.stem)
    except WorldError as exc:
        raise WorldError(f"world file {p}: {exc}") from exc


def default_world_path() -> Path:
    """Path of the built-in world YAML (package data ``agv_hw_sim/worlds/``)."""
    return Path(str(resources.files("agv_hw_sim").joinpath("worlds", DEFAULT_WORLD_RESOURCE)))


def default_world() -> World:
    """The built-in hall resembling the paper's experiment (see worlds/default_world.yaml)."""
    return load_world(default_world_path())
