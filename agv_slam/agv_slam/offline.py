"""``slam_offline``: re-run the landmark detector and EKF-SLAM on a recorded MCAP bag.

    slam_offline IN.mcap OUT.mcap [--params-file stack.yaml] [--landmarks {auto,scan,bag}]

Reads ``/joint_states`` and ``/scan`` (runs the detector core, exactly as the
``landmark_detector`` node does) or, for bags without scans, the recorded
``/landmarks``, in log-time order through ``agv_msgs_py.mcap_io.read_messages``, feeds
them to the same :class:`agv_slam.slam_pipeline.SlamPipeline` as the ``ekf_slam`` node,
and writes ``/landmarks``, ``/slam/odom`` and ``/slam/landmarks`` with
``agv_msgs_py.mcap_io.McapWriter``. No DDS, no clock: every output message carries
the log time of the input message that produced it and is encoded with zeroed CDR
padding (:mod:`agv_slam.cdr`; rclpy leaves padding uninitialized), so the same input
and parameters give a byte-identical output file.

Parameters come from the ``ekf_slam`` and ``landmark_detector`` sections of a ROS
params YAML (the stack's file, the nodes' defaults otherwise). Prints the throughput
in × real time. A missing, empty or corrupt input is one line on stderr and exit
code 1; a bad parameter exit code 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

from agv_msgs_py.config import ConfigError, config_from_mapping, load_ros_parameters
from agv_msgs_py.conventions import (
    TOPIC_JOINT_STATES,
    TOPIC_LANDMARKS,
    TOPIC_SCAN,
    TOPIC_SLAM_LANDMARKS,
    TOPIC_SLAM_ODOM,
)
from agv_msgs_py.conversions import (
    ConversionError,
    landmark_array_to_points,
    stamp_to_ns,
    wheel_state,
)
from agv_msgs_py.mcap_io import (
    McapError,
    McapWriter,
    bag_summary,
    deserialize,
    read_messages,
)
from agv_slam.cdr import encode_odometry, encode_pose_array
from agv_slam.detector import DetectorConfig, ScanError
from agv_slam.slam_config import SlamConfig
from agv_slam.slam_pipeline import (
    FrameError,
    MapPublishGate,
    PipelineStats,
    SlamPipeline,
    detections_in_laser_frame,
)

EXIT_BAD_INPUT = 1
EXIT_BAD_PARAMETER = 2
PROG = "slam_offline"


@dataclass
class OfflineResult:
    """What one replay did."""

    stats: PipelineStats
    landmark_source: str  # "scan" or "bag"
    messages_in: int
    messages_out: int
    bag_duration_s: float
    wall_s: float
    scans_skipped: int
    n_landmarks: int

    @property
    def speed_x_real_time(self) -> float:
        return self.bag_duration_s / self.wall_s if self.wall_s > 0 else float("inf")


def load_configs(params_file: str | None) -> tuple[SlamConfig, DetectorConfig]:
    """The ``ekf_slam`` and ``landmark_detector`` configs of a params file (defaults if None)."""
    if params_file is None:
        return SlamConfig(), DetectorConfig()
    slam = config_from_mapping(SlamConfig, load_ros_parameters(params_file, "ekf_slam"))
    det = config_from_mapping(DetectorConfig,
                              load_ros_parameters(params_file, "landmark_detector"))
    return slam, det


def replay(in_path: str, out_path: str, slam_cfg: SlamConfig, det_cfg: DetectorConfig,
           landmarks: str = "auto") -> OfflineResult:
    """Run the pipeline over ``in_path`` and write the estimates to ``out_path``.

    ``landmarks``: ``scan`` (detect on /scan), ``bag`` (recorded /landmarks) or ``auto``
    (scan if the bag has scans). Raises McapError for unusable input.
    """
    from agv_slam.detector_node import landmarks_from_scan  # the node's own conversion

    t0 = time.perf_counter()
    summary = bag_summary(in_path)
    counts = summary["counts"]
    if counts.get(TOPIC_JOINT_STATES, 0) == 0:
        raise McapError(f"{in_path}: no {TOPIC_JOINT_STATES} messages (topics: "
                        f"{', '.join(summary['topics']) or 'none'})")
    if landmarks == "auto":
        landmarks = "scan" if counts.get(TOPIC_SCAN, 0) else "bag"
    source_topic = TOPIC_SCAN if landmarks == "scan" else TOPIC_LANDMARKS
    if counts.get(source_topic, 0) == 0:
        raise McapError(f"{in_path}: no {source_topic} messages to take landmarks from")
    pipe = SlamPipeline(slam_cfg)
    gate = MapPublishGate(1.0 / slam_cfg.publish_rate_hz)
    n_in = n_out = skipped = 0
    left, right = slam_cfg.left_wheel_joint, slam_cfg.right_wheel_joint
    from agv_slam.ekf_node import landmarks_message, odometry_from_estimate

    with McapWriter(out_path) as out:
        for topic in (TOPIC_SLAM_ODOM, TOPIC_SLAM_LANDMARKS, TOPIC_LANDMARKS):
            out.add_topic(topic, "nav_msgs/msg/Odometry" if topic == TOPIC_SLAM_ODOM
                          else "geometry_msgs/msg/PoseArray")
        for bm in read_messages(in_path, topics=[TOPIC_JOINT_STATES, source_topic]):
            n_in += 1
            msg = deserialize(bm)
            if bm.topic == TOPIC_JOINT_STATES:
                try:
                    ws = wheel_state(msg, left, right)
                except ConversionError:
                    pipe.stats.nonfinite += 1
                    continue
                est = pipe.on_wheel_state(ws.stamp_ns, ws.left_position, ws.right_position,
                                          ws.left_velocity, ws.right_velocity)
                if est is not None:
                    out.write_serialized(TOPIC_SLAM_ODOM,
                                         encode_odometry(odometry_from_estimate(est)),
                                         bm.log_time_ns, est.stamp_ns)
                    n_out += 1
            else:
                if bm.topic == TOPIC_SCAN:
                    try:
                        lm_msg = landmarks_from_scan(msg, det_cfg)
                    except ScanError:
                        skipped += 1
                        continue
                    out.write_serialized(TOPIC_LANDMARKS, encode_pose_array(lm_msg),
                                         bm.log_time_ns, stamp_to_ns(lm_msg.header.stamp))
                    n_out += 1
                else:
                    lm_msg = msg
                try:
                    pts = detections_in_laser_frame(landmark_array_to_points(lm_msg),
                                                    lm_msg.header.frame_id, slam_cfg)
                except FrameError:
                    skipped += 1
                    continue
                pipe.on_landmarks(stamp_to_ns(lm_msg.header.stamp), pts)
            pipe.drain_warnings()
            if gate.due(pipe):
                out.write_serialized(TOPIC_SLAM_LANDMARKS, encode_pose_array(
                    landmarks_message(pipe)), bm.log_time_ns, pipe.map_stamp_ns)
                n_out += 1
    wall = time.perf_counter() - t0
    return OfflineResult(pipe.stats, landmarks, n_in, n_out, float(summary["duration_s"]), wall,
                         skipped, pipe.ekf.n_landmarks)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG, description="Re-run landmark detection and EKF-SLAM on an MCAP bag "
        "(same cores and parameters as the landmark_detector and ekf_slam nodes); writes "
        "/landmarks, /slam/odom and /slam/landmarks. Same input => byte-identical output.")
    p.add_argument("input", help="input MCAP bag with /joint_states and /scan or /landmarks")
    p.add_argument("output", help="output MCAP file (overwritten)")
    p.add_argument("--params-file", help="ROS params YAML; reads its 'ekf_slam' and "
                   "'landmark_detector' sections (default: the nodes' defaults)")
    p.add_argument("--landmarks", choices=("auto", "scan", "bag"), default="auto",
                   help="detect on /scan, use the recorded /landmarks, or auto (scan if "
                   "present; default)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``slam_offline``."""
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        slam_cfg, det_cfg = load_configs(args.params_file)
    except (ConfigError, OSError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_PARAMETER
    try:
        res = replay(args.input, args.output, slam_cfg, det_cfg, args.landmarks)
    except McapError as exc:
        print(f"{PROG}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return EXIT_BAD_INPUT
    s = res.stats
    print(f"{PROG}: {s.wheel_states} joint states, {s.detections} landmark sets (from "
          f"{res.landmark_source}), {res.n_landmarks} landmarks; {s.late_detections} late, "
          f"{s.duplicate_stamps} duplicate, {s.encoder_resyncs} encoder resyncs, "
          f"{s.resets} resets, {res.scans_skipped} skipped")
    print(f"{PROG}: {res.bag_duration_s:.1f} s of bag in {res.wall_s:.2f} s = "
          f"{res.speed_x_real_time:.0f}x real time -> {args.output} "
          f"({res.messages_out} messages)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
