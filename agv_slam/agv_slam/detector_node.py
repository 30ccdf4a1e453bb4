"""``landmark_detector`` node: /scan (LaserScan) → /landmarks (PoseArray of rod centres).

A thin node around :func:`agv_slam.detector.landmarks_in_scan` (the scan rule it shares
with ``slam_offline``): rod centres are published with the scan's header (laser frame,
scan stamp). Scans it cannot use are skipped — nothing is published for them — with one
throttled warning per cause, and so are suspicious beams (NaN, negative, over range_max);
the node keeps running. /scan is taken raw and read by ``agv_msgs_py.cdr`` (rclpy for
bytes it does not handle, :class:`agv_msgs_py.raw_topics.RawReader`); the outputs are
published as their CDR bytes (``docs/design.md``, I/O of the robot nodes).
"""

from __future__ import annotations

from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from sensor_msgs.msg import LaserScan, PointCloud2

from agv_msgs_py.cdr import (
    CdrError,
    CdrHeader,
    CdrLaserScan,
    decode_laser_scan,
    encode_point_array,
    encode_point_cloud,
)
from agv_msgs_py.conventions import (
    TOPIC_LANDMARK_SHAPES,
    TOPIC_LANDMARKS,
    TOPIC_SCAN,
    DiagnosticLevel,
    node_topic,
)
from agv_msgs_py.conversions import (
    ConversionError,
    LandmarkShapes,
    cdr_laser_scan,
    landmark_shape_records,
    make_landmark_array,
    make_landmark_shape_cloud,
)
from agv_msgs_py.diagnostics import TaskStatus, status_name, summary_status
from agv_msgs_py.node_diagnostics import NodeDiagnostics
from agv_msgs_py.node_runtime import ThrottledWarner, run_node
from agv_msgs_py.parameters import ConfigBinding
from agv_msgs_py.qos import SENSOR_QOS, qos_for_topic
from agv_msgs_py.raw_topics import RawReader
from agv_slam.detector import Rods
from agv_slam.detector_base import DetectorConfig, ScanError
from agv_slam.scan_landmarks import BEAM_PROBLEMS, landmarks_in_scan

NODE_NAME = "landmark_detector"


def landmarks_from_scan(msg: LaserScan, cfg: DetectorConfig) -> PoseArray:
    """Detections of one scan as a PoseArray with the scan's header (what the node publishes)."""
    return make_landmark_array(msg.header, landmarks_in_scan(msg, cfg).points)


def rod_shapes(rods: Rods) -> LandmarkShapes:
    """The rods' centres and diameter estimates as the arrays of a landmark shape cloud."""
    return LandmarkShapes(rods.points, rods.diameter_m, rods.diameter_sigma_m,
                          rods.diameter_min_m, rods.diameter_max_m, rods.beams.astype("int64"))


def shape_cloud(msg: LaserScan, rods: Rods) -> PointCloud2:
    """The rods' diameters as a landmark shape cloud with the scan's header (one point per
    /landmarks pose, same order)."""
    return make_landmark_shape_cloud(msg.header, rod_shapes(rods))


def detection_bytes(header: CdrHeader, rods: Rods) -> tuple[bytes, bytes]:
    """What the node publishes for a scan with ``header``: the CDR bytes of
    ``landmarks_from_scan`` (/landmarks) and of ``shape_cloud`` (/landmarks/shape), the
    scan's stamp and frame verbatim."""
    stamp = (header.sec, header.nanosec)
    return (encode_point_array(stamp, header.frame_id, rods.points),
            encode_point_cloud(stamp, header.frame_id, landmark_shape_records(rod_shapes(rods))))


class LandmarkDetectorNode(Node):
    """Subscribes /scan, publishes /landmarks and /landmarks/shape; parameters from
    :class:`DetectorConfig`."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self._binding = ConfigBinding(self, DetectorConfig, on_change=self._on_config)
        self._warner = ThrottledWarner(self)
        self._pub = self.create_publisher(PoseArray, node_topic(TOPIC_LANDMARKS),
                                          qos_for_topic(TOPIC_LANDMARKS))
        self._pub_shape = self.create_publisher(PointCloud2, node_topic(TOPIC_LANDMARK_SHAPES),
                                                qos_for_topic(TOPIC_LANDMARK_SHAPES))
        self._sub = self.create_subscription(LaserScan, node_topic(TOPIC_SCAN), self._on_scan,
                                             SENSOR_QOS, raw=True)
        self._read_scan = RawReader[CdrLaserScan](self._warner, self._sub.topic_name, LaserScan,
                                                  decode_laser_scan, cdr_laser_scan)
        self.scans_used = 0
        self.scans_skipped = 0
        self._detections = 0
        cfg = self._binding.config
        self._diag = NodeDiagnostics(self, cfg.diagnostics, self._detection_diagnostics)
        self._diag_scan = self._diag.monitor(self._sub.topic_name)
        self.get_logger().info(
            f"detecting {cfg.rod_diameter_m * 100:.1f} cm rods with method '{cfg.method}' "
            f"on {self._sub.topic_name} -> {self._pub.topic_name}")

    def _on_config(self, cfg: DetectorConfig) -> None:
        self.get_logger().info(f"parameters updated (method '{cfg.method}')")

    def _detection_diagnostics(self, now_s: float) -> list[TaskStatus]:
        """The ``landmark_detector: detection`` status: scans used and skipped."""
        used, skipped = self.scans_used, self.scans_skipped
        level = DiagnosticLevel.WARN if skipped and not used else DiagnosticLevel.OK
        return [summary_status(
            status_name(self.get_name(), "detection"), level,
            "every scan skipped" if level else "ok", {
                "method": self._binding.config.method, "scans_used": used,
                "scans_skipped": skipped,
                "rods_per_scan": self._detections / used if used else float("nan")})]

    def _on_scan(self, data: bytes) -> None:
        scan = self._read_scan(data)
        if scan is None:  # neither decoder could read it (warned)
            self._diag.unreadable(self._diag_scan)
            self.scans_skipped += 1
            return
        self._diag.received(self._diag_scan, scan.header)
        try:
            det = landmarks_in_scan(scan, self._binding.config)
            out, shapes = detection_bytes(scan.header, det.rods)
        except (ScanError, ConversionError, CdrError) as exc:
            self.scans_skipped += 1
            self._diag_scan.dropped += 1
            cause = getattr(exc, "cause", "bad_scan")
            self._warner.warn(cause, f"skipping scan: {exc}")
            return
        for cause, n in det.problems.items():
            self._warner.warn(cause, f"{n} {BEAM_PROBLEMS[cause]} ignored in a scan")
        self.scans_used += 1
        self._detections += len(det.points)
        self._pub.publish(out)
        self._pub_shape.publish(shapes)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``landmark_detector``."""
    return run_node(LandmarkDetectorNode, executable=NODE_NAME,
                    description=__doc__ or "", configs=[DetectorConfig], argv=args)


if __name__ == "__main__":
    raise SystemExit(main())
