"""Landmark map files: what ``ekf_slam`` saves and loads (YAML, format version 1).

Pure Python + numpy. Each landmark is listed readably (x, y and its 2x2 covariance); the
full landmark covariance block (2n x 2n, with the correlations) follows as base64
float64. Layout and rationale: ``docs/maps.md``.
"""

from __future__ import annotations

import base64
import math
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from agv_msgs_py.conventions import FRAME_MAP
from agv_slam.errors import AgvSlamError

FloatArray = npt.NDArray[np.float64]

#: Value of the ``format`` key: what kind of file this is.
FORMAT_NAME = "agv_slam/landmark_map"
#: Format version this module writes (and the only one it reads).
FORMAT_VERSION = 1
#: Relative asymmetry of the covariance block tolerated (then symmetrized).
_SYMMETRY_RTOL = 1e-9
#: Smallest eigenvalue tolerated, relative to the largest (round-off of a PSD matrix).
_PSD_RTOL = 1e-9


class MapFileError(AgvSlamError, ValueError):
    """A map file cannot be read or written; ``field`` names the offending entry."""

    def __init__(self, field_name: str, reason: str, path: str | os.PathLike[str] | None = None
                 ) -> None:
        where = f"{path}: " if path is not None else ""
        super().__init__(f"{where}{field_name}: {reason}")
        self.field = field_name
        self.reason = reason
        self.path = None if path is None else str(path)


@dataclass(frozen=True)
class LandmarkMap:
    """A landmark map: positions (n, 2) in ``frame_id`` and their joint covariance (2n, 2n).

    ``parameters`` records what the map was built with (robot description, measurement
    noise, rod diameter; informational: :func:`parameter_differences` compares them);
    ``robot_pose`` is the estimate (x, y, yaw) when the map was saved, if known.
    """

    landmarks: FloatArray
    covariance: FloatArray
    frame_id: str = FRAME_MAP
    stamp_ns: int = 0
    parameters: Mapping[str, Any] = field(default_factory=dict)
    robot_pose: FloatArray | None = None

    def __post_init__(self) -> None:
        lm = np.array(self.landmarks, dtype=float)
        if lm.size == 0:
            lm = lm.reshape(0, 2)
        if lm.ndim != 2 or lm.shape[1] != 2:
            raise MapFileError("landmarks", f"shape {lm.shape}, expected (n, 2)")
        n = lm.shape[0]
        bad = np.flatnonzero(~np.all(np.isfinite(lm), axis=1))
        if bad.size:
            raise MapFileError(f"landmarks[{int(bad[0])}]", "position is not finite")
        cov = np.array(self.covariance, dtype=float)
        if cov.size == 0 and n == 0:
            cov = cov.reshape(0, 0)
        if cov.shape != (2 * n, 2 * n):
            raise MapFileError("covariance", f"shape {cov.shape}, expected ({2 * n}, {2 * n}) "
                               f"for {n} landmarks")
        if not np.all(np.isfinite(cov)):
            raise MapFileError("covariance", "has non-finite entries")
        scale = float(np.max(np.abs(cov))) if cov.size else 0.0
        if cov.size and float(np.max(np.abs(cov - cov.T))) > _SYMMETRY_RTOL * max(scale, 1e-300):
            raise MapFileError("covariance", "is not symmetric")
        cov = 0.5 * (cov + cov.T)
        in_blocks = 0  # non-zero entries within the 2x2 diagonal blocks
        for j in range(n):
            b = cov[2 * j:2 * j + 2, 2 * j:2 * j + 2]
            if not (b[0, 0] > 0.0 and b[0, 0] * b[1, 1] - b[0, 1] ** 2 > 0.0):
                raise MapFileError(f"landmarks[{j}].covariance_m2",
                                   f"{b.tolist()} is not positive definite")
            in_blocks += int(np.count_nonzero(b))
        # independent landmarks (a surveyed map): PSD already, every block being PD
        if n and np.count_nonzero(cov) > in_blocks:
            ev = np.linalg.eigvalsh(cov)
            if ev[0] < -_PSD_RTOL * ev[-1]:
                raise MapFileError("covariance", f"is not positive semi-definite (smallest "
                                   f"eigenvalue {ev[0]:.3g}, largest {ev[-1]:.3g})")
        if not isinstance(self.frame_id, str) or not self.frame_id:
            raise MapFileError("frame_id", f"{self.frame_id!r} is not a frame name")
        pose = self.robot_pose
        if pose is not None:
            pose = np.array(pose, dtype=float).reshape(-1)
            if pose.shape != (3,) or not np.all(np.isfinite(pose)):
                raise MapFileError("robot_pose", f"{pose.tolist()} is not a finite (x, y, yaw)")
            pose.setflags(write=False)
        lm.setflags(write=False)
        cov.setflags(write=False)
        object.__setattr__(self, "landmarks", lm)
        object.__setattr__(self, "covariance", cov)
        object.__setattr__(self, "stamp_ns", int(self.stamp_ns))
        object.__setattr__(self, "parameters", dict(self.parameters))
        object.__setattr__(self, "robot_pose", pose)

    @property
    def n_landmarks(self) -> int:
        return int(self.landmarks.shape[0])

    def marginals(self) -> FloatArray:
        """(n, 2, 2) covariance of each landmark (the diagonal blocks)."""
        n = self.n_landmarks
        c = self.covariance.reshape(n, 2, n, 2)
        idx = np.arange(n)
        return c[idx, :, idx, :].copy()


#: libyaml's safe loader where PyYAML has it (the same constructors: the same values; 1000
#: landmarks in ~0.3 s instead of ~3.5 s), else the pure-Python one.
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _Dumper(yaml.SafeDumper):
    """Mappings in block style, lists of scalars in flow style (a 2x2 as two short rows)."""


def _represent_list(dumper: yaml.SafeDumper, data: list[Any]) -> yaml.Node:
    flat = all(not isinstance(x, (list, dict)) for x in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flat)


_Dumper.add_representer(list, _represent_list)


def _encode_array(a: FloatArray) -> dict[str, Any]:
    return {"shape": list(a.shape), "dtype": "float64", "byte_order": "little",
            "encoding": "base64",
            "data": base64.b64encode(np.ascontiguousarray(a, dtype="<f8").tobytes()).decode()}


def _decode_array(doc: Any, name: str, path: str | os.PathLike[str] | None) -> FloatArray:
    if not isinstance(doc, Mapping):
        raise MapFileError(name, "expected a mapping with shape, dtype, encoding, data", path)
    if doc.get("dtype") != "float64" or doc.get("encoding") != "base64" or doc.get(
            "byte_order", "little") != "little":
        raise MapFileError(name, "only dtype float64, byte_order little, encoding base64 are "
                           f"supported, got {doc.get('dtype')!r}/{doc.get('byte_order')!r}/"
                           f"{doc.get('encoding')!r}", path)
    shape = doc.get("shape")
    if (not isinstance(shape, list) or len(shape) != 2
            or not all(isinstance(s, int) and s >= 0 for s in shape)):
        raise MapFileError(f"{name}.shape", f"{shape!r} is not two non-negative integers", path)
    try:
        raw = base64.b64decode(str(doc.get("data", "")), validate=True)
    except ValueError as exc:
        raise MapFileError(f"{name}.data", f"not base64: {exc}", path) from None
    if len(raw) != 8 * shape[0] * shape[1]:
        raise MapFileError(f"{name}.data", f"{len(raw)} bytes, shape {shape} needs "
                           f"{8 * shape[0] * shape[1]}", path)
    return np.frombuffer(raw, dtype="<f8").astype(float).reshape(shape)


def _number(value: Any, name: str, path: str | os.PathLike[str] | None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MapFileError(name, f"{value!r} is not a finite number", path)
    return float(value)


def map_to_document(m: LandmarkMap) -> dict[str, Any]:
    """The YAML document of a map (plain Python types)."""
    marg = m.marginals()
    doc: dict[str, Any] = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "frame_id": m.frame_id,
        "stamp_ns": m.stamp_ns,
        "parameters": dict(m.parameters),
    }
    if m.robot_pose is not None:
        doc["robot_pose"] = {"x_m": float(m.robot_pose[0]), "y_m": float(m.robot_pose[1]),
                             "yaw_rad": float(m.robot_pose[2])}
    doc["landmarks"] = [
        {"id": j, "x_m": float(p[0]), "y_m": float(p[1]),
         "covariance_m2": [[float(c[0, 0]), float(c[0, 1])], [float(c[1, 0]), float(c[1, 1])]]}
        for j, (p, c) in enumerate(zip(m.landmarks, marg, strict=True))]
    doc["covariance"] = _encode_array(m.covariance)
    return doc


def map_from_document(doc: Any, path: str | os.PathLike[str] | None = None) -> LandmarkMap:
    """Validate a parsed YAML document and build the map; MapFileError names the field.

    ``covariance`` (the full block) is optional: without it the landmarks are independent
    (block diagonal of their ``covariance_m2``); with it, its diagonal blocks must equal
    the listed ``covariance_m2`` (an edited landmark list with a stale block is refused).
    """
    if not isinstance(doc, Mapping):
        raise MapFileError("<document>", "not a YAML mapping", path)
    if doc.get("format") != FORMAT_NAME:
        raise MapFileError("format", f"{doc.get('format')!r}, expected {FORMAT_NAME!r}", path)
    version = doc.get("version")
    if version != FORMAT_VERSION:
        raise MapFileError("version", f"{version!r}, this build reads version {FORMAT_VERSION}",
                           path)
    known = {"format", "version", "frame_id", "stamp_ns", "parameters", "robot_pose",
             "landmarks", "covariance"}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise MapFileError(unknown[0], f"unknown key (known: {sorted(known)})", path)
    frame = doc.get("frame_id", FRAME_MAP)
    if not isinstance(frame, str) or not frame:
        raise MapFileError("frame_id", f"{frame!r} is not a frame name", path)
    stamp = doc.get("stamp_ns", 0)
    if isinstance(stamp, bool) or not isinstance(stamp, int):
        raise MapFileError("stamp_ns", f"{stamp!r} is not an integer", path)
    params = doc.get("parameters") or {}
    if not isinstance(params, Mapping):
        raise MapFileError("parameters", "not a mapping", path)
    pose = None
    if doc.get("robot_pose") is not None:
        rp = doc["robot_pose"]
        if not isinstance(rp, Mapping):
            raise MapFileError("robot_pose", "not a mapping with x_m, y_m, yaw_rad", path)
        pose = np.array([_number(rp.get(k), f"robot_pose.{k}", path)
                         for k in ("x_m", "y_m", "yaw_rad")])
    items = doc.get("landmarks")
    if items is None:
        items = []
    if not isinstance(items, list):
        raise MapFileError("landmarks", "not a list", path)
    n = len(items)
    lm = np.zeros((n, 2))
    marg = np.zeros((n, 2, 2))
    for j, it in enumerate(items):
        name = f"landmarks[{j}]"
        if not isinstance(it, Mapping):
            raise MapFileError(name, "not a mapping with x_m, y_m, covariance_m2", path)
        extra = sorted(set(it) - {"id", "x_m", "y_m", "covariance_m2"})
        if extra:
            raise MapFileError(f"{name}.{extra[0]}", "unknown key", path)
        lm[j] = (_number(it.get("x_m"), f"{name}.x_m", path),
                 _number(it.get("y_m"), f"{name}.y_m", path))
        c = it.get("covariance_m2")
        if not (isinstance(c, list) and len(c) == 2
                and all(isinstance(r, list) and len(r) == 2 for r in c)):
            raise MapFileError(f"{name}.covariance_m2", f"{c!r} is not a 2x2 list", path)
        marg[j] = [[_number(v, f"{name}.covariance_m2", path) for v in r] for r in c]
        if marg[j, 0, 1] != marg[j, 1, 0]:
            raise MapFileError(f"{name}.covariance_m2", "is not symmetric", path)
    if doc.get("covariance") is None:
        cov = np.zeros((2 * n, 2 * n))
        for j in range(n):
            cov[2 * j:2 * j + 2, 2 * j:2 * j + 2] = marg[j]
    else:
        cov = _decode_array(doc["covariance"], "covariance", path)
        if cov.shape != (2 * n, 2 * n):
            raise MapFileError("covariance.shape", f"{list(cov.shape)} for {n} landmarks, "
                               f"expected [{2 * n}, {2 * n}]", path)
        for j in range(n):
            block = cov[2 * j:2 * j + 2, 2 * j:2 * j + 2]
            if not np.allclose(block, marg[j], rtol=1e-12, atol=0.0):
                raise MapFileError(f"landmarks[{j}].covariance_m2", "differs from the diagonal "
                                   "block of covariance (edited list, stale block: remove "
                                   "covariance to treat the landmarks as independent)", path)
    try:
        return LandmarkMap(lm, cov, frame, stamp, params, pose)
    except MapFileError as exc:
        raise MapFileError(exc.field, exc.reason, path) from None


def save_map(m: LandmarkMap, path: str | os.PathLike[str]) -> Path:
    """Write ``m`` to ``path`` atomically (a temporary file renamed over it); the path."""
    out = Path(path)
    text = ("# Landmark map of agv_slam's ekf_slam (format described in docs/maps.md).\n"
            + yaml.dump(map_to_document(m), Dumper=_Dumper, sort_keys=False,
                        default_flow_style=False, width=100))
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", dir=out.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, out)
    except OSError as exc:
        raise MapFileError("<file>", f"cannot write: {exc}", path) from None
    return out


def load_map(path: str | os.PathLike[str]) -> LandmarkMap:
    """Read and validate a map file (MapFileError names the field that is wrong)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise MapFileError("<file>", f"cannot read: {exc.strerror or exc}", path) from None
    try:
        doc = yaml.load(text, Loader=_LOADER)  # noqa: S506 - a safe loader
    except yaml.YAMLError as exc:
        raise MapFileError("<document>", f"not YAML: {str(exc).splitlines()[0]}", path) from None
    return map_from_document(doc, path)


def parameter_differences(m: LandmarkMap, current: Mapping[str, Any], rtol: float = 1e-9
                          ) -> list[str]:
    """``name: map value != current value`` for each parameter both know and that differ."""
    out = []
    for k in sorted(set(m.parameters) & set(current)):
        a, b = m.parameters[k], current[k]
        if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(
                a, bool) and not isinstance(b, bool):
            same = math.isclose(float(a), float(b), rel_tol=rtol, abs_tol=1e-12)
        else:
            same = a == b
        if not same:
            out.append(f"{k}: map {a!r} != current {b!r}")
    return out


def map_parameters(config: Any) -> dict[str, Any]:
    """The parameters a map records (``config``: an ``agv_slam.slam_config.SlamConfig``):
    the robot description, the measurement noise and the rod diameter."""
    from dataclasses import fields

    from agv_msgs_py.robot import ROD_DIAMETER_M

    out: dict[str, Any] = {f"robot.{f.name}": getattr(config.robot, f.name)
                           for f in fields(config.robot)}
    out.update(range_sigma_m=config.noise.range_sigma_m, bearing_sigma_rad=config.noise.bearing_sigma_rad,
               rod_diameter_m=ROD_DIAMETER_M)
    return out
