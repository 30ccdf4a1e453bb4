"""One LaserScan message to rod centres: the entry point of ``landmark_detector`` and
``slam_offline`` (input checks, beam problems, :func:`agv_slam.detector.detect_rods`); no
rclpy.

Design notes: ``docs/design.md`` (detector.py).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, Protocol

import numpy as np
import numpy.typing as npt

from agv_slam.detector import Rods, detect_rods
from agv_slam.detector_base import DetectorConfig, ScanError, validate_scan

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
RealArray = npt.NDArray[np.floating[Any]]


#: Ignored beams worth a warning: cause → what they are.
BEAM_PROBLEMS = {
    "nan_beams": "NaN ranges",
    "negative_beams": "negative finite ranges",
    "over_range_beams": "finite ranges above range_max",
}


def beam_problems(ranges: npt.ArrayLike, range_max: float) -> dict[str, int]:
    """Counts of ignored beams worth a warning, by cause (:data:`BEAM_PROBLEMS`; empty if none).

    ±inf are REP 117 values (no return / too close) and below-range_min returns are
    plausible, so they are not reported; NaN, negative finite values and finite values
    above the scan's ``range_max`` mean a driver or a bag is off.
    """
    r = np.asarray(ranges)
    finite = np.isfinite(r)
    counts = {
        "nan_beams": int(r.size - np.count_nonzero(finite | np.isinf(r))),
        "negative_beams": int(np.count_nonzero(finite & (r < 0.0))),
    }
    if math.isfinite(range_max):
        counts["over_range_beams"] = int(np.count_nonzero(finite & (r > range_max)))
    return {k: v for k, v in counts.items() if v}


class ScanDetection(NamedTuple):
    """What :func:`landmarks_in_scan` found in one usable scan."""

    rods: Rods  # rod centres [m] in the scan frame, by bearing, and their diameters
    ranges: npt.NDArray[Any]  # the scan's ranges, as given
    range_max: float  # the scan's own range_max [m]

    @property
    def points(self) -> FloatArray:
        """(N, 2) rod centres [m] in the scan frame."""
        return self.rods.points

    @property
    def problems(self) -> dict[str, int]:
        """:func:`beam_problems` of the scan (counted when asked: the node warns, the replay
        does not)."""
        return beam_problems(self.ranges, self.range_max)


class _FrameOf(Protocol):
    @property
    def frame_id(self) -> str: ...


class LaserScanFields(Protocol):
    """The LaserScan fields the detector reads: a ``sensor_msgs/LaserScan`` message, or
    ``agv_msgs_py.cdr.CdrLaserScan`` decoded from its bytes."""

    @property
    def header(self) -> _FrameOf: ...
    @property
    def angle_min(self) -> float: ...
    @property
    def angle_max(self) -> float: ...
    @property
    def angle_increment(self) -> float: ...
    @property
    def range_min(self) -> float: ...
    @property
    def range_max(self) -> float: ...
    @property
    def ranges(self) -> Any: ...  # float32 sequence (array.array or numpy: no copy)


def landmarks_in_scan(scan: LaserScanFields, cfg: DetectorConfig) -> ScanDetection:
    """Rod centres of one LaserScan with ``cfg.method``: the rule of ``landmark_detector``
    and ``slam_offline``.

    Raises :class:`ScanError` (``cause`` = wrong_frame, empty_scan, bad_angles,
    bad_increment, beam_count_mismatch, bad_ranges) for a scan that cannot be used: a
    ``header.frame_id`` other than ``cfg.robot.laser_frame`` ('' accepts any; consumers place
    detections with the configured laser mount), angle fields that do not fit the ranges
    (:func:`validate_scan`). The scan's ``range_min``/``range_max`` narrow the configured
    limits when they are sane (finite, 0 <= min < max).
    """
    frame_id = scan.header.frame_id
    laser_frame = cfg.robot.laser_frame_id
    if laser_frame and frame_id != laser_frame:
        raise ScanError("wrong_frame", f"scan frame_id '{frame_id}' is not robot.laser_frame "
                        f"'{laser_frame}' (set robot.laser_frame, '' accepts any)")
    r = np.asarray(scan.ranges, dtype=np.float32)
    a_min, a_inc = float(scan.angle_min), float(scan.angle_increment)
    validate_scan(r.size, a_min, float(scan.angle_max), a_inc)
    lo, hi = float(scan.range_min), float(scan.range_max)
    sane = math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo < hi
    rods = detect_rods(r, a_min, a_inc, cfg, scan_range_min=lo if sane else None,
                       scan_range_max=hi if sane else None)
    return ScanDetection(rods, r, hi)
