"""``landmark_detector`` node: /scan (LaserScan) → /landmarks (PoseArray of rod centres).

A thin node around :mod:`agv_slam.detector`: it checks the scan's header and angle
fields, runs the configured detector and publishes the rod centres with the scan's
header (laser frame, scan stamp; the agv_msgs_py convention). Scans it cannot use are
skipped — nothing is published for them — with one throttled warning per cause; the
node keeps running. Individual bad beams (NaN, ±inf, negative, out of the range
limits) are not an error: the detector ignores them.

Frame policy: a scan whose ``frame_id`` differs from ``laser_frame`` is skipped (and
warned about). Consumers such as ``ekf_slam`` place detections with the configured
laser mount pose, so processing a scan from another sensor or frame would corrupt the
map silently; set ``laser_frame`` to the right name, or to '' to accept any frame.
"""

from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from sensor_msgs.msg import LaserScan

from agv_msgs_py.conventions import (
    SENSOR_QOS,
    TOPIC_LANDMARKS,
    TOPIC_SCAN,
    qos_for_topic,
)
from agv_msgs_py.conversions import ConversionError, make_landmark_array, scan_ranges
from agv_msgs_py.node_runtime import ThrottledWarner, run_node
from agv_msgs_py.parameters import ConfigBinding
from agv_slam.detector import DetectorConfig, ScanError, detect_landmarks, validate_scan

NODE_NAME = "landmark_detector"
_BEAM_PROBLEMS = {
    "nan_beams": "NaN ranges",
    "negative_beams": "negative finite ranges",
    "over_range_beams": "finite ranges above range_max",
}


def landmarks_from_scan(msg: LaserScan, cfg: DetectorConfig) -> PoseArray:
    """Detections of one scan as a PoseArray with the scan's header.

    Raises :class:`ScanError` (``cause`` = wrong_frame, empty_scan, bad_angles,
    bad_increment, beam_count_mismatch ...) for a scan that cannot be used. The
    message's ``range_min``/``range_max`` narrow the configured limits when sane.
    """
    if cfg.laser_frame and msg.header.frame_id != cfg.laser_frame:
        raise ScanError("wrong_frame", f"scan frame_id '{msg.header.frame_id}' is not "
                        f"laser_frame '{cfg.laser_frame}' (set laser_frame, '' accepts any)")
    ranges = scan_ranges(msg)
    validate_scan(ranges.size, float(msg.angle_min), float(msg.angle_max),
                  float(msg.angle_increment))
    lo, hi = float(msg.range_min), float(msg.range_max)
    sane = math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo < hi
    pts = detect_landmarks(ranges, float(msg.angle_min), float(msg.angle_increment), cfg,
                           scan_range_min=lo if sane else None,
                           scan_range_max=hi if sane else None)
    return make_landmark_array(msg.header, pts)


def beam_problems(msg: LaserScan) -> dict[str, int]:
    """Counts of ignored beams worth a warning, by cause (empty when all is well).

    ±inf are REP 117 values (no return / too close) and below-range_min returns are
    plausible, so they are not reported; NaN, negative finite values and finite values
    above ``range_max`` mean a driver or a bag is off.
    """
    r = scan_ranges(msg)
    finite = np.isfinite(r)
    counts = {
        "nan_beams": int(r.size - np.count_nonzero(finite | np.isinf(r))),
        "negative_beams": int(np.count_nonzero(finite & (r < 0.0))),
    }
    if math.isfinite(msg.range_max):
        counts["over_range_beams"] = int(np.count_nonzero(finite & (r > msg.range_max)))
    return {k: v for k, v in counts.items() if v}


class LandmarkDetectorNode(Node):
    """Subscribes /scan, publishes /landmarks; parameters from :class:`DetectorConfig`."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self._binding = ConfigBinding(self, DetectorConfig, on_change=self._on_config)
        self._warner = ThrottledWarner(self)
        self._pub = self.create_publisher(PoseArray, TOPIC_LANDMARKS,
                                          qos_for_topic(TOPIC_LANDMARKS))
        self._sub = self.create_subscription(LaserScan, TOPIC_SCAN, self._on_scan, SENSOR_QOS)
        self.scans_used = 0
        self.scans_skipped = 0
        cfg = self._binding.config
        self.get_logger().info(
            f"detecting {cfg.rod_diameter_m * 100:.1f} cm rods with method '{cfg.method}' "
            f"on {self._sub.topic_name} -> {self._pub.topic_name}")

    def _on_config(self, cfg: DetectorConfig) -> None:
        self.get_logger().info(f"parameters updated (method '{cfg.method}')")

    def _on_scan(self, msg: LaserScan) -> None:
        try:
            out = landmarks_from_scan(msg, self._binding.config)
        except (ScanError, ConversionError) as exc:
            self.scans_skipped += 1
            cause = getattr(exc, "cause", "bad_scan")
            self._warner.warn(cause, f"skipping scan: {exc}")
            return
        for cause, n in beam_problems(msg).items():
            self._warner.warn(cause, f"{n} {_BEAM_PROBLEMS[cause]} ignored in a scan")
        self.scans_used += 1
        self._pub.publish(out)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``landmark_detector``."""
    return run_node(LandmarkDetectorNode, executable=NODE_NAME,
                    description=__doc__ or "", configs=[DetectorConfig], argv=args)


if __name__ == "__main__":
    raise SystemExit(main())
