"""``mrclam_to_mcap``: one robot of a UTIAS MRCLAM dataset → a rosbag2-compatible MCAP.

    mrclam_to_mcap DATASET_DIR ROBOT OUT.mcap [--params-file mrclam.yaml]
        [--start-s S] [--duration-s D]

Writes ``/joint_states`` (the wheels of a virtual diff-drive whose r and 2s are the
``ekf_slam`` section's ``wheel_radius_m`` / ``wheel_separation_m``, or the
``mrclam_to_mcap`` section's where it has them), ``/landmarks``
(PoseArray per camera frame in the ``laser_frame`` of that section, barcodes dropped),
``/ground_truth`` (Odometry, Vicon) and ``/ground_truth/landmarks`` (PoseArray of the
Vicon landmark positions, once, latched) with :class:`agv_msgs_py.mcap_io.McapWriter`;
log time = stamp. Reads ``.dat`` or ``.dat.xz``. Exit 1 on unusable input, 2 on a bad
parameter.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agv_msgs_py.cdr import encode_joint_state, encode_planar_odometry, encode_point_array
from agv_msgs_py.config import ConfigError, config_from_mapping, load_ros_parameters
from agv_msgs_py.conventions import (
    FRAME_BASE_LINK,
    TOPIC_GROUND_TRUTH,
    TOPIC_JOINT_STATES,
    TOPIC_LANDMARKS,
)
from agv_msgs_py.mcap_io import McapError, McapWriter, qos_profiles_yaml
from agv_msgs_py.qos import LATCHED_QOS
from agv_slam.mrclam import (
    MrclamError,
    RobotRecording,
    load_landmarks,
    load_robot,
    wheel_angles,
    wheel_rates,
)
from agv_slam.slam_config import SlamConfig

PROG = "mrclam_to_mcap"
EXIT_BAD_INPUT = 1
EXIT_BAD_PARAMETER = 2
#: The Vicon landmark positions (evaluation only: nothing in the stack subscribes).
TOPIC_LANDMARKS_TRUTH = "/ground_truth/landmarks"
#: frame_id of the Vicon poses.
FRAME_VICON = "vicon"
#: The params file shipped for MRCLAM (robot geometry, sensor noise, gates).
DEFAULT_PARAMS = Path(__file__).resolve().parents[1] / "config" / "mrclam.yaml"
#: The compressed copy of MRCLAM Dataset 1 committed with the project.
DEFAULT_DATASET = Path(__file__).resolve().parents[2] / "data" / "mrclam" / "MRCLAM_Dataset1"


@dataclass(frozen=True)
class BagCounts:
    """Messages written per topic."""

    joint_states: int
    landmark_sets: int
    detections: int
    ground_truth: int


def slam_config(params_file: str | Path | None) -> SlamConfig:
    """The ``ekf_slam`` section of ``params_file`` (the shipped mrclam.yaml if None)."""
    path = str(params_file) if params_file is not None else str(installed_params())
    return config_from_mapping(SlamConfig, load_ros_parameters(path, "ekf_slam"))


def bag_config(params_file: str | Path | None) -> SlamConfig:
    """What the bag is written with: :func:`slam_config` with the ``mrclam_to_mcap``
    section's parameters on top (``robot.wheel_radius_m`` / ``robot.wheel_separation_m`` of
    the virtual drive, when the SLAM is given a calibrated geometry that differs from it)."""
    path = str(params_file) if params_file is not None else str(installed_params())
    params = load_ros_parameters(path, "ekf_slam")
    params.update(load_ros_parameters(path, PROG))
    return config_from_mapping(SlamConfig, params)


def installed_params() -> Path:
    """mrclam.yaml: the source tree's, else the installed share/agv_slam/config copy."""
    if DEFAULT_PARAMS.exists():
        return DEFAULT_PARAMS
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("agv_slam")) / "config" / "mrclam.yaml"


def write_bag(rec: RobotRecording, landmarks_xy: np.ndarray, out_path: str | Path,
              cfg: SlamConfig) -> BagCounts:
    """Write ``rec`` as a bag (see the module docstring); returns the message counts."""
    rate_r, rate_l = wheel_rates(rec.v_m_s, rec.w_rad_s, cfg.robot.wheel_radius_m,
                                 cfg.robot.wheel_separation_m)
    phi_r, phi_l = wheel_angles(rec.odom_stamps_ns, rate_r, rate_l)
    names = [cfg.robot.left_wheel_joint, cfg.robot.right_wheel_joint]
    frame = cfg.robot.laser_frame or FRAME_BASE_LINK
    # (log time, order, topic, bytes): joint state before a camera frame of the same stamp
    events: list[tuple[int, int, str, bytes]] = []
    for k, t in enumerate(rec.odom_stamps_ns.tolist()):
        events.append((t, 0, TOPIC_JOINT_STATES, encode_joint_state(
            t, names, (phi_l[k], phi_r[k]), (rate_l[k], rate_r[k]))))
    zero_cov = np.zeros((3, 3))
    for k, t in enumerate(rec.truth_stamps_ns.tolist()):
        events.append((t, 1, TOPIC_GROUND_TRUTH, encode_planar_odometry(
            t, FRAME_VICON, FRAME_BASE_LINK, rec.truth_poses[k], zero_cov, 0.0, 0.0)))
    for d in rec.detections:
        events.append((d.stamp_ns, 2, TOPIC_LANDMARKS,
                       encode_point_array(d.stamp_ns, frame, d.points)))
    events.sort(key=lambda e: (e[0], e[1]))
    t_first = events[0][0] if events else 0
    with McapWriter(out_path) as w:
        w.add_topic(TOPIC_JOINT_STATES, "sensor_msgs/msg/JointState")
        w.add_topic(TOPIC_LANDMARKS, "geometry_msgs/msg/PoseArray")
        w.add_topic(TOPIC_GROUND_TRUTH, "nav_msgs/msg/Odometry")
        w.add_topic(TOPIC_LANDMARKS_TRUTH, "geometry_msgs/msg/PoseArray",
                    qos_profiles_yaml([LATCHED_QOS]))
        w.write_serialized(TOPIC_LANDMARKS_TRUTH,
                           encode_point_array(t_first, FRAME_VICON, landmarks_xy), t_first)
        for t, _, topic, data in events:
            w.write_serialized(topic, data, t)
    return BagCounts(len(rec.odom_stamps_ns), len(rec.detections),
                     sum(d.points.shape[0] for d in rec.detections), len(rec.truth_stamps_ns))


def convert(dataset_dir: str | Path, robot: int, out_path: str | Path, cfg: SlamConfig,
            start_s: float = 0.0, duration_s: float | None = None
            ) -> tuple[RobotRecording, BagCounts]:
    """Load robot ``robot`` of ``dataset_dir`` (optionally a time window) and write its bag."""
    rec = load_robot(dataset_dir, robot)
    if start_s > 0.0 or duration_s is not None:
        rec = rec.window(start_s, rec.duration_s if duration_s is None else duration_s)
    _, lm_xy = load_landmarks(dataset_dir)
    return rec, write_bag(rec, lm_xy, out_path, cfg)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``mrclam_to_mcap``."""
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", help="folder with RobotK_*.dat[.xz] and Landmark_Groundtruth.dat")
    ap.add_argument("robot", type=int, help="robot number 1-5")
    ap.add_argument("output", help="output MCAP file (overwritten)")
    ap.add_argument("--params-file", default=None,
                    help="ROS params YAML whose 'ekf_slam' section gives the virtual wheel "
                    "radius/separation, joint names and sensor frame (default: mrclam.yaml)")
    ap.add_argument("--start-s", type=float, default=0.0, help="skip this much [s]")
    ap.add_argument("--duration-s", type=float, default=None, help="keep this much [s]")
    args = ap.parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        cfg = bag_config(args.params_file)
    except (ConfigError, OSError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_PARAMETER
    try:
        rec, n = convert(args.dataset, args.robot, args.output, cfg, args.start_s,
                         args.duration_s)
    except (MrclamError, McapError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"{PROG}: robot {args.robot}, {rec.duration_s:.1f} s: {n.joint_states} joint states "
          f"(r = {cfg.robot.wheel_radius_m:g} m, 2s = {cfg.robot.wheel_separation_m:g} m), "
          f"{n.landmark_sets} landmark sets ({n.detections} detections), {n.ground_truth} "
          f"ground-truth poses -> {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
