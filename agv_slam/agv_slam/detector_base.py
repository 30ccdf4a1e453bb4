"""What the parts of the pole detector share: its parameters (:class:`DetectorConfig`), its
error (:class:`ScanError`), a scan's input checks and the switch between the numpy code and
the C extension ``_detector_c`` (identical results); no rclpy.

Design notes: ``docs/design.md`` (detector.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from agv_msgs_py.config import ConfigError, param, validate_fields
from agv_msgs_py.diagnostics import DiagnosticsConfig
from agv_msgs_py.robot import LASER_MIN_RANGE_M, LASER_RANGE_SIGMA_M, ROD_DIAMETER_M
from agv_msgs_py.robot_description import RobotDescription
from agv_slam.errors import AgvSlamError
from agv_slam.kernels import implementation_from_env, load_extension

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
RealArray = npt.NDArray[np.floating[Any]]


#: Largest scan span accepted [rad] (a full turn plus rounding).
MAX_SCAN_SPAN_RAD = 2.0 * math.pi + 1e-6

#: Environment variable that picks the implementation of spike_rods, cluster_rods,
#: fit_circles and rod_diameters when this module is imported: "compiled" runs the C
#: extension _detector_c (built by make build), "pure" the numpy code; both give
#: identical results (agv_slam/test/test_detector_compiled.py).
IMPLEMENTATION_ENV = "AGV_DETECTOR_IMPL"
#: The implementation in use (read at each call: tests set it to compare the two).
IMPLEMENTATION = implementation_from_env(IMPLEMENTATION_ENV)


class ScanError(AgvSlamError, ValueError):
    """A scan is inconsistent (angles vs ranges, bad increment ...).

    ``cause`` is a short stable key (for per-cause throttled warnings).
    """

    def __init__(self, cause: str, message: str) -> None:
        super().__init__(message)
        self.cause = cause


@dataclass(frozen=True)
class DetectorConfig:
    """Parameters of the ``landmark_detector`` node and of the offline replay."""

    method: str = param("cluster", "Detector: 'cluster' (segments, shape tests) or 'spike' "
                        "(the paper's range-spike rule)", choices=("cluster", "spike"))
    rod_diameter_m: float = param(ROD_DIAMETER_M, "Diameter of the landmark rods [m]",
                                  min=0.005, max=1.0)
    min_range_m: float = param(LASER_MIN_RANGE_M, "Beams shorter than this are ignored [m]",
                               min=0.0, max=100.0)
    max_range_m: float = param(8.0, "Rods farther than this are not reported [m]; longer "
                               "returns still bound the objects in front of them",
                               min=0.1, max=100.0)
    # The robot description (robot.* parameters); scans not in robot.laser_frame are skipped.
    robot: RobotDescription = field(default_factory=RobotDescription)
    diagnostics: DiagnosticsConfig = field(default_factory=DiagnosticsConfig)
    range_sigma_m: float = param(LASER_RANGE_SIGMA_M, "Range noise sigma of the laser [m]: "
                                 "weighs the circle fit against the angular extent in the "
                                 "reported rod diameters", min=0.0, max=1.0)
    diameter_tolerance_m: float = param(
        0.005, "Both methods: an object is a rod when rod_diameter_m lies within this of the "
        "diameter bounds its beams allow (angular extent and range: diameter_bounds); "
        "covers what a ray model lacks (beam width, mixed edge returns, rods off size) [m]",
        min=0.0, max=1.0)
    spike_threshold_m: float = param(0.5, "spike: (r[i-1]-r[i]) + (r[i+1]-r[i]) above this "
                                     "marks beam i [m]", min=0.0, max=100.0)
    spike_one_side_threshold_m: float = param(0.3, "spike: one side alone above this marks "
                                              "beam i [m]", min=0.0, max=100.0)
    spike_merge_gap_m: float = param(0.1, "spike: adjacent beams closer in range than this "
                                     "belong to the same object [m]", min=0.0, max=10.0)
    cluster_gap_m: float = param(0.05, "cluster: range-independent part of the segmentation "
                                 "gap (noise allowance, ~3·sqrt(2)·sigma) [m]", min=0.0, max=10.0)
    cluster_breakpoint_angle_rad: float = param(
        math.radians(10.0), "cluster: adaptive breakpoint angle lambda; the gap grows as "
        "r·sin(inc)/sin(lambda-inc), so surfaces seen at more than lambda stay one segment "
        "[rad]", min=0.02, max=1.5)
    max_skipped_beams: int = param(1, "Unknown beams (NaN, below min range) bridged inside a "
                                   "rod and, in cluster mode, between a segment and its "
                                   "neighbour", min=0, max=10)
    cluster_line_tolerance_m: float = param(0.03, "cluster: a candidate whose edge point continues "
                                            "the line of the next two points within this is a "
                                            "wall end, not a rod [m] (0 disables)",
                                            min=0.0, max=1.0)

    def __post_init__(self) -> None:
        validate_fields(self)
        if self.min_range_m >= self.max_range_m:
            raise ConfigError("min_range_m", f"must be below max_range_m ({self.max_range_m})")
        if self.spike_one_side_threshold_m > self.spike_threshold_m:
            raise ConfigError("spike_one_side_threshold_m",
                              f"must not exceed spike_threshold_m ({self.spike_threshold_m})")
        if 2.0 * self.spike_merge_gap_m >= self.spike_threshold_m or \
                self.spike_merge_gap_m >= self.spike_one_side_threshold_m:
            raise ConfigError("spike_merge_gap_m", "must be below spike_one_side_threshold_m "
                              "and half of spike_threshold_m (a rod's own beams must not spike)")

    @property
    def rod_radius_m(self) -> float:
        """Rod radius R [m]."""
        return 0.5 * self.rod_diameter_m


# --- input checks ----------------------------------------------------------------------
def validate_scan(n_ranges: int, angle_min: float, angle_max: float,
                  angle_increment: float) -> None:
    """Check a scan's angle fields against its number of ranges; raise :class:`ScanError`.

    ROS ``LaserScan``: beam i is at ``angle_min + i·angle_increment`` and the last one at
    ``angle_max``, so ``n = (angle_max - angle_min)/angle_increment + 1`` (±0.5 beam for
    float32 rounding).
    """
    if not (math.isfinite(angle_min) and math.isfinite(angle_max)):
        raise ScanError("bad_angles", f"non-finite angle_min/angle_max ({angle_min}, {angle_max})")
    check_increment(angle_increment, n_ranges)
    if n_ranges == 0:
        raise ScanError("empty_scan", "scan has no ranges")
    steps = (angle_max - angle_min) / angle_increment
    if abs(steps - (n_ranges - 1)) > 0.5:
        raise ScanError("beam_count_mismatch",
                        f"{n_ranges} ranges but angle_min/max/increment imply "
                        f"{round(steps) + 1} beams")


def check_increment(angle_increment: float, n_ranges: int) -> None:
    """Raise :class:`ScanError` unless the increment is finite, > 0 and the span ≤ 2π."""
    if not (math.isfinite(angle_increment) and angle_increment > 0.0):
        raise ScanError("bad_increment", f"angle_increment must be finite and > 0, "
                        f"got {angle_increment}")
    if (n_ranges - 1) * angle_increment > MAX_SCAN_SPAN_RAD:
        raise ScanError("bad_increment", f"{n_ranges} beams of {angle_increment} rad span more "
                        "than a full turn")


# --- the compiled path (_detector_c.c) -------------------------------------------------
def compiled_detector() -> Any:
    """``agv_slam._detector_c``, built by ``make build`` (setup.py's ext_modules)."""
    return load_extension("_detector_c", IMPLEMENTATION_ENV)


def as_f64(a: npt.ArrayLike) -> FloatArray:
    """``a`` as the 1-D float64 C-contiguous array the compiled code reads."""
    return np.ascontiguousarray(a, dtype=np.float64)


def as_intp(a: npt.ArrayLike) -> IntArray:
    """``a`` as the 1-D intp C-contiguous array the compiled code reads."""
    return np.ascontiguousarray(a, dtype=np.intp)
