"""``slam_offline``: re-run the landmark detector and EKF-SLAM on a recorded MCAP bag.

Design notes: ``docs/design.md`` (offline.py).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import struct
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agv_msgs_py.bag_metadata import CLOCK_KEY, LOG_TIME_INPUT, LOG_TIME_KEY, SOURCE_BAG_KEY
from agv_msgs_py.blas import limit_blas_threads
from agv_msgs_py.cdr import (
    CdrError,
    CdrJointState,
    decode_joint_state,
    decode_laser_scan,
    decode_pose_array,
    encode_planar_odometry,
    encode_point_array,
    encode_tf_message,
)
from agv_msgs_py.config import ConfigError, config_from_mapping, load_ros_parameters
from agv_msgs_py.conventions import (
    FRAME_BASE_LINK,
    FRAME_MAP,
    TOPIC_JOINT_STATES,
    TOPIC_LANDMARKS,
    TOPIC_SCAN,
    TOPIC_SLAM_LANDMARKS,
    TOPIC_SLAM_ODOM,
    TOPIC_TF,
    TOPIC_TF_STATIC,
)
from agv_msgs_py.conversions import (
    ConversionError,
    WheelState,
    landmark_array_to_points,
    wheel_state,
    wheel_state_from,
)
from agv_msgs_py.mcap_io import (
    BagMessage,
    McapError,
    McapTruncatedWarning,
    McapWriter,
    deserialize,
    read_bag_metadata,
    read_messages,
)
from agv_slam.detector_base import DetectorConfig, ScanError
from agv_slam.map_file import MapFileError, save_map
from agv_slam.pipeline_io import (
    FrameError,
    MapPublishGate,
    PipelineStats,
    PoseEstimate,
    detections_in_laser_frame,
    estimate_transforms,
    laser_mount_transform,
)
from agv_slam.scan_landmarks import landmarks_in_scan
from agv_slam.slam_config import SlamConfig
from agv_slam.slam_pipeline import SlamPipeline

EXIT_BAD_INPUT = 1
EXIT_BAD_PARAMETER = 2
PROG = "slam_offline"
#: Bag log time per entry of :attr:`OfflineResult.windows` [s].
WINDOW_S = 10.0

FloatArray = npt.NDArray[np.float64]
TF_TYPE = "tf2_msgs/msg/TFMessage"
#: ((sec, nanosec), frame_id, laser-frame detections (N, 2)) of a scan or landmark set.
LandmarkSet = tuple[tuple[int, int], str, FloatArray]


@dataclass(frozen=True)
class WindowCost:
    """CPU spent on one window of bag log time, and whether a pose search ran in it."""

    start_s: float  # from the first message [s]
    bag_s: float  # log-time span of the window [s]
    cpu_s: float  # process CPU time spent on its messages [s]
    searching: bool  # the pipeline was relocalizing (lost, or no start pose) in it

    @property
    def speed_x_real_time_per_cpu(self) -> float:
        return self.bag_s / self.cpu_s if self.cpu_s > 0 else float("inf")


@dataclass
class OfflineResult:
    """What one replay did."""

    stats: PipelineStats
    landmark_source: str  # "scan" or "bag"
    messages_in: int
    messages_out: int
    bag_duration_s: float  # log-time span of the replayed messages
    wall_s: float
    scans_skipped: int
    n_landmarks: int
    cpu_s: float = 0.0  # process CPU time of the replay
    #: the replay's cost per :data:`WINDOW_S` of bag log time, in order
    windows: tuple[WindowCost, ...] = ()
    startup_cpu_s: float = 0.0  # of cpu_s: the pipeline's set-up (loading a map, its index)

    @property
    def speed_x_real_time(self) -> float:
        return self.bag_duration_s / self.wall_s if self.wall_s > 0 else float("inf")

    @property
    def speed_x_real_time_per_cpu(self) -> float:
        """Bag seconds per CPU second (load-independent on a shared machine)."""
        return self.bag_duration_s / self.cpu_s if self.cpu_s > 0 else float("inf")

    def slowest_window(self, searching: bool | None = None) -> WindowCost | None:
        """The full window with the fewest bag seconds per CPU second (of those with
        ``searching`` as given; None: any); None if there is none."""
        full = [w for w in self.windows if w.bag_s >= 0.5 * WINDOW_S
                and (searching is None or w.searching == searching)]
        return min(full, key=lambda w: w.speed_x_real_time_per_cpu, default=None)


def load_configs(params_file: str | None) -> tuple[SlamConfig, DetectorConfig]:
    """The ``ekf_slam`` and ``landmark_detector`` configs of a params file (defaults if None)."""
    if params_file is None:
        return SlamConfig(), DetectorConfig()
    slam = config_from_mapping(SlamConfig, load_ros_parameters(params_file, "ekf_slam"))
    det = config_from_mapping(DetectorConfig,
                              load_ros_parameters(params_file, "landmark_detector"))
    return slam, det


def _has_messages(path: str, topic: str) -> bool:
    """Whether the bag holds a message on ``topic`` (an indexed bag: one chunk read)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", McapTruncatedWarning)  # warned once, by the replay
        it = read_messages(path, topics=[topic])
        try:
            return next(it, None) is not None
        finally:
            it.close()  # type: ignore[attr-defined]


def wheel_state_of(bm: BagMessage, left: str, right: str) -> WheelState:
    """A recorded JointState → the wheels' :class:`WheelState` (hand CDR decoder, rclpy
    fallback; ``wheel_state_from`` as the ``ekf_slam`` node; raises ConversionError)."""
    try:
        js = decode_joint_state(bm.data)
    except CdrError:
        return wheel_state(deserialize(bm), left, right)
    return wheel_state_from(js.header.stamp_ns, js.name, js.position, js.velocity, left, right)


_STAMP = struct.Struct("<iI")
_F64 = struct.Struct("<d")


class WheelStateReader:
    """:func:`wheel_state_of` with the layout of the last JointState remembered.

    A recording repeats one layout (frame id, joint names, array lengths): when a
    message has the same length and the same bytes outside the stamp and the numbers,
    the two wheels' doubles are read at their known offsets; anything else goes through
    :func:`wheel_state_of`. The results are the same either way.
    """

    def __init__(self, left: str, right: str) -> None:
        self.left, self.right = left, right
        self._size = -1
        self._fixed: list[tuple[int, int, bytes]] = []  # (start, end, bytes) to compare
        self._offsets: tuple[int, int, int, int] | None = None  # pos L, pos R, vel L, vel R

    def __call__(self, bm: BagMessage) -> WheelState:
        data = bm.data
        if len(data) == self._size and all(data[a:e] == v for a, e, v in self._fixed):
            sec, nsec = _STAMP.unpack_from(data, 4)
            pl, pr, vl, vr = self._offsets  # type: ignore[misc]
            return WheelState(sec * 1_000_000_000 + nsec, _F64.unpack_from(data, pl)[0],
                              _F64.unpack_from(data, pr)[0],
                              _F64.unpack_from(data, vl)[0] if vl >= 0 else math.nan,
                              _F64.unpack_from(data, vr)[0] if vr >= 0 else math.nan)
        self._size = -1
        try:
            js = decode_joint_state(data)
        except CdrError:
            return wheel_state(deserialize(bm), self.left, self.right)
        ws = wheel_state_from(js.header.stamp_ns, js.name, js.position, js.velocity,
                              self.left, self.right)  # raises ConversionError
        self._learn(data, js, js.name.index(self.left), js.name.index(self.right))
        return ws

    def _learn(self, data: bytes, js: CdrJointState, il: int, ir: int) -> None:
        """Remember the layout of a JointState the hand decoder read."""
        buf = np.frombuffer(data, dtype=np.uint8)

        def start(a: np.ndarray) -> int:
            return int(a.__array_interface__["data"][0] - buf.__array_interface__["data"][0])

        pos0 = start(js.position) if js.position.size else -1
        vel0 = start(js.velocity) if js.velocity.size else -1
        pos_end = pos0 + 8 * js.position.size
        vel_end = vel0 + 8 * js.velocity.size if vel0 >= 0 else pos_end
        has_vel = js.velocity.size > max(il, ir)
        # constant parts: encapsulation, then everything but the stamp and the doubles
        self._fixed = [(0, 4, bytes(data[0:4])), (12, pos0, bytes(data[12:pos0]))]
        if vel0 >= 0:
            self._fixed.append((pos_end, vel0, bytes(data[pos_end:vel0])))
        self._fixed.append((vel_end, len(data), bytes(data[vel_end:])))
        self._offsets = (pos0 + 8 * il, pos0 + 8 * ir, vel0 + 8 * il if has_vel else -1,
                         vel0 + 8 * ir if has_vel else -1)
        self._size = len(data)


def detect_in_scan(bm: BagMessage, cfg: DetectorConfig) -> LandmarkSet:
    """Detections of a recorded LaserScan: ``landmarks_in_scan`` as the ``landmark_detector``
    node runs it, on the CDR bytes (rclpy fallback); raises ScanError."""
    try:
        sc = decode_laser_scan(bm.data)
        stamp = sc.header.sec, sc.header.nanosec
    except CdrError:
        sc = deserialize(bm)
        stamp = sc.header.stamp.sec, sc.header.stamp.nanosec
    return stamp, sc.header.frame_id, landmarks_in_scan(sc, cfg).points


def recorded_landmarks(bm: BagMessage) -> LandmarkSet:
    """A recorded /landmarks PoseArray → ((sec, nanosec), frame_id, (N, 2) points)."""
    try:
        pa = decode_pose_array(bm.data)
        return (pa.header.sec, pa.header.nanosec), pa.header.frame_id, pa.points_xy()
    except CdrError:
        msg = deserialize(bm)
        return ((msg.header.stamp.sec, msg.header.stamp.nanosec), msg.header.frame_id,
                landmark_array_to_points(msg))


def odometry_cdr(est: PoseEstimate, map_frame: str = FRAME_MAP,
                 base_frame: str = FRAME_BASE_LINK) -> bytes:
    """/slam/odom bytes of an estimate — ``encode_odometry(odometry_from_estimate(est))``."""
    return encode_planar_odometry(est.stamp_ns, map_frame, base_frame, est.pose,
                                  est.covariance, est.linear_velocity, est.angular_velocity)


def output_custom_data(in_path: str) -> dict[str, str]:
    """``custom_data`` of the output bag: log times are the input's, on the input's clock."""
    try:
        meta = read_bag_metadata(in_path)
    except McapError:  # unreadable metadata: the messages decide whether the input is usable
        meta = None
    custom = (meta or {}).get("custom_data") or {}
    return {LOG_TIME_KEY: LOG_TIME_INPUT, CLOCK_KEY: str(custom.get(CLOCK_KEY, "unknown")),
            SOURCE_BAG_KEY: os.path.basename(in_path)}


def replay(in_path: str, out_path: str, slam_cfg: SlamConfig, det_cfg: DetectorConfig,
           landmarks: str = "auto", duration_s: float | None = None) -> OfflineResult:
    """Run the pipeline over ``in_path`` and write the estimates to ``out_path``.

    ``landmarks``: ``scan`` (detect on /scan), ``bag`` (recorded /landmarks) or ``auto``
    (scan if the bag has scans). ``duration_s``: replay only the messages logged within
    that many seconds of the first one. Raises McapError for unusable input. Messages are
    decoded from their CDR bytes by :mod:`agv_msgs_py.cdr` (rclpy for anything else) and
    the outputs encoded the same way: no message objects on the hot path.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    path = str(in_path)
    if not _has_messages(path, TOPIC_JOINT_STATES):
        raise McapError(f"{path}: no {TOPIC_JOINT_STATES} messages")
    if landmarks == "auto":
        landmarks = "scan" if _has_messages(path, TOPIC_SCAN) else "bag"
    source_topic = TOPIC_SCAN if landmarks == "scan" else TOPIC_LANDMARKS
    if landmarks == "bag" and not _has_messages(path, TOPIC_LANDMARKS) or (
            landmarks == "scan" and not _has_messages(path, TOPIC_SCAN)):
        raise McapError(f"{path}: no {source_topic} messages to take landmarks from")
    pipe = SlamPipeline(slam_cfg)
    gate = MapPublishGate(1.0 / slam_cfg.outputs.publish_rate_hz)
    n_in = n_out = skipped = 0
    first_ns = last_ns = -1
    left, right = slam_cfg.robot.left_wheel_joint, slam_cfg.robot.right_wheel_joint
    span_ns = None if duration_s is None else round(duration_s * 1e9)
    landmark_set: Callable[[BagMessage], LandmarkSet] = (
        (lambda bm: detect_in_scan(bm, det_cfg)) if landmarks == "scan" else recorded_landmarks)
    on_wheel, on_landmarks = pipe.on_wheel_state, pipe.on_landmarks
    read_wheels = WheelStateReader(left, right)
    windows: list[WindowCost] = []
    window_ns = round(WINDOW_S * 1e9)
    win_cpu = time.process_time()  # the windows start after the pipeline's set-up
    startup_cpu = win_cpu - c0  # (a map file loaded and indexed)
    win_end_ns, searching = -1, False
    with McapWriter(out_path, custom_data=output_custom_data(path)) as out:
        for topic in (TOPIC_SLAM_ODOM, TOPIC_SLAM_LANDMARKS, TOPIC_LANDMARKS):
            out.add_topic(topic, "nav_msgs/msg/Odometry" if topic == TOPIC_SLAM_ODOM
                          else "geometry_msgs/msg/PoseArray")
        tf_topics = ([TOPIC_TF] if slam_cfg.outputs.publish_tf else []) + (
            [TOPIC_TF_STATIC] if slam_cfg.outputs.publish_laser_tf else [])
        for topic in tf_topics:
            out.add_topic(topic, TF_TYPE)
        write = out.write_serialized

        def emit(est: PoseEstimate, log_ns: int) -> int:
            """/slam/odom and, as the node, /tf with it; returns the messages written."""
            write(TOPIC_SLAM_ODOM, odometry_cdr(est, slam_cfg.robot.map_frame,
                                                slam_cfg.robot.base_frame), log_ns, est.stamp_ns)
            if not slam_cfg.outputs.publish_tf:
                return 1
            write(TOPIC_TF, encode_tf_message(estimate_transforms(est, slam_cfg)), log_ns,
                  est.stamp_ns)
            return 2

        for bm in read_messages(path, topics=[TOPIC_JOINT_STATES, source_topic]):
            log_ns = bm.log_time_ns
            if span_ns is not None and first_ns >= 0 and log_ns - first_ns > span_ns:
                break
            n_in += 1
            if first_ns < 0:
                first_ns = log_ns
                if slam_cfg.outputs.publish_laser_tf:  # /tf_static first, as a latched publisher's
                    write(TOPIC_TF_STATIC, encode_tf_message(
                        [laser_mount_transform(slam_cfg, log_ns)]), log_ns, log_ns)
                    n_out += 1
            if log_ns >= win_end_ns:
                if win_end_ns >= 0:
                    c = time.process_time()
                    windows.append(WindowCost((win_end_ns - window_ns - first_ns) * 1e-9,
                                              WINDOW_S, c - win_cpu, searching))
                    win_cpu, searching = c, pipe.searching
                win_end_ns = (first_ns + window_ns * (1 + (log_ns - first_ns) // window_ns))
            last_ns = log_ns
            if bm.topic == TOPIC_JOINT_STATES:
                try:
                    ws = read_wheels(bm)
                except ConversionError:
                    pipe.stats.nonfinite += 1
                    continue
                est = on_wheel(ws.stamp_ns, ws.left_position, ws.right_position,
                               ws.left_velocity, ws.right_velocity)
                late = pipe.superseded_estimate()  # the node drops it; here every stamp counts
                if late is not None:
                    n_out += emit(late, log_ns)
            else:
                try:
                    stamp, frame, pts = landmark_set(bm)
                except ScanError:
                    skipped += 1
                    continue
                stamp_ns = stamp[0] * 1_000_000_000 + stamp[1]
                if landmarks == "scan":
                    write(TOPIC_LANDMARKS, encode_point_array(stamp, frame, pts), log_ns,
                          stamp_ns)
                    n_out += 1
                try:
                    pts = detections_in_laser_frame(pts, frame, slam_cfg)
                except FrameError:
                    skipped += 1
                    continue
                on_landmarks(stamp_ns, pts)
                searching = searching or pipe.searching
                est = pipe.released_estimate()  # as the node: the pose held for it
            if est is not None:
                n_out += emit(est, log_ns)
            if pipe.warnings:
                pipe.drain_warnings()
            if gate.due(pipe):
                write(TOPIC_SLAM_LANDMARKS, encode_point_array(
                    pipe.map_stamp_ns, slam_cfg.robot.map_frame, pipe.ekf.landmarks()), log_ns,
                    pipe.map_stamp_ns)
                n_out += 1
    if slam_cfg.map.save_file:  # as ekf_slam's save on shutdown
        save_map(pipe.current_map(), slam_cfg.map.save_file)
    c_end = time.process_time()
    if win_end_ns >= 0:
        windows.append(WindowCost((win_end_ns - window_ns - first_ns) * 1e-9,
                                  (last_ns - (win_end_ns - window_ns)) * 1e-9, c_end - win_cpu,
                                  searching))
    wall, cpu = time.perf_counter() - t0, c_end - c0
    duration_s = (last_ns - first_ns) * 1e-9 if first_ns >= 0 else 0.0
    return OfflineResult(pipe.stats, landmarks, n_in, n_out, duration_s, wall, skipped,
                         pipe.ekf.n_landmarks, cpu, tuple(windows), startup_cpu)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG, description="Re-run landmark detection and EKF-SLAM on an MCAP bag "
        "(same cores and parameters as the landmark_detector and ekf_slam nodes); writes "
        "/landmarks, /slam/odom, /slam/landmarks, /tf and /tf_static. Same input => byte-identical output.")
    p.add_argument("input", help="input MCAP bag with /joint_states and /scan or /landmarks")
    p.add_argument("output", help="output MCAP file (overwritten)")
    p.add_argument("--params-file", help="ROS params YAML; reads its 'ekf_slam' and "
                   "'landmark_detector' sections (default: the nodes' defaults)")
    p.add_argument("--landmarks", choices=("auto", "scan", "bag"), default="auto",
                   help="detect on /scan, use the recorded /landmarks, or auto (scan if "
                   "present; default)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="replay only the first S seconds of the bag (log time; default: all)")
    p.add_argument("--save-map", metavar="FILE", help="write the final landmark map to FILE "
                   "(docs/maps.md; overrides the params file's save_map_file)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``slam_offline``."""
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    limit_blas_threads()  # as the nodes do (agv_msgs_py/blas.py)
    try:
        slam_cfg, det_cfg = load_configs(args.params_file)
        if args.save_map:
            slam_cfg = dataclasses.replace(
                slam_cfg, map=dataclasses.replace(slam_cfg.map, save_file=args.save_map))
    except (ConfigError, OSError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_PARAMETER
    try:
        if args.duration is not None and not args.duration > 0.0:
            print(f"{PROG}: error: --duration must be > 0, got {args.duration}", file=sys.stderr)
            return EXIT_BAD_PARAMETER
        res = replay(args.input, args.output, slam_cfg, det_cfg, args.landmarks, args.duration)
    except McapError as exc:
        print(f"{PROG}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except MapFileError as exc:  # map_file unreadable or save_map_file unwritable
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_PARAMETER
    s = res.stats
    print(f"{PROG}: {s.wheel_states} joint states, {s.detections} landmark sets (from "
          f"{res.landmark_source}), {res.n_landmarks} landmarks; {s.late_detections} late, "
          f"{s.duplicate_stamps} duplicate, {s.encoder_resyncs} encoder resyncs, "
          f"{s.resets} resets, {res.scans_skipped} skipped")
    print(f"{PROG}: {res.bag_duration_s:.1f} s of bag in {res.wall_s:.2f} s = "
          f"{res.speed_x_real_time:.0f}x real time ({res.speed_x_real_time_per_cpu:.0f}x per "
          f"CPU-second) -> {args.output} ({res.messages_out} messages)")
    slow, lost = res.slowest_window(), res.slowest_window(searching=True)
    if slow is not None:
        n_lost = sum(w.searching for w in res.windows)
        print(f"{PROG}: set-up {res.startup_cpu_s:.2f} CPU-s; slowest {WINDOW_S:.0f} s window: "
              f"{slow.speed_x_real_time_per_cpu:.0f}x per CPU-second at {slow.start_s:.0f} s"
              + ("" if lost is None else f"; while relocalizing ({n_lost} windows): "
                 f"{lost.speed_x_real_time_per_cpu:.0f}x at {lost.start_s:.0f} s"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
