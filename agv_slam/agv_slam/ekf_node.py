"""``ekf_slam`` node: /joint_states + /landmarks → /slam/odom, /slam/landmarks, markers, path.

Design notes: ``docs/design.md`` (agv_slam/agv_slam/ekf_node.py).
"""

from __future__ import annotations

import pathlib
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from agv_msgs_py import robot
from agv_msgs_py.cdr import (
    CdrJointState,
    CdrPoseArray,
    decode_joint_state,
    decode_pose_array,
    encode_path,
    encode_planar_odometry,
    encode_point_array,
    encode_tf_message,
)
from agv_msgs_py.config import ConfigError
from agv_msgs_py.conventions import (
    FRAME_BASE_LINK,
    FRAME_MAP,
    SERVICE_RESET,
    TOPIC_INITIAL_POSE,
    TOPIC_JOINT_STATES,
    TOPIC_LANDMARKS,
    TOPIC_ROBOT_FOOTPRINT,
    TOPIC_SLAM_LANDMARKS,
    TOPIC_SLAM_MARKERS,
    TOPIC_SLAM_ODOM,
    TOPIC_SLAM_PATH,
    TOPIC_SLAM_STATUS,
    TOPIC_TF,
    TOPIC_TF_STATIC,
    DiagnosticLevel,
    node_topic,
)
from agv_msgs_py.conversions import (
    ConversionError,
    cdr_joint_state,
    cdr_pose_array,
    make_diagnostic_status,
    make_footprint_marker,
    make_header,
    make_landmark_array,
    make_landmark_markers,
    make_odometry,
    make_tf_message,
    pose_to_pose2d,
    tf_message_available,
    wheel_state_from,
)
from agv_msgs_py.diagnostics import TaskStatus, status_name, summary_status
from agv_msgs_py.node_diagnostics import NodeDiagnostics
from agv_msgs_py.node_runtime import ThrottledWarner, run_node
from agv_msgs_py.parameters import ConfigBinding
from agv_msgs_py.qos import qos_for_topic
from agv_msgs_py.raw_topics import RawReader
from agv_slam.consistency import Health
from agv_slam.map_file import (
    LandmarkMap,
    MapFileError,
    load_map,
    map_parameters,
    parameter_differences,
    save_map,
)
from agv_slam.pipeline_io import (
    FrameError,
    MapPublishGate,
    PoseEstimate,
    detections_in_laser_frame,
    estimate_transforms,
    laser_mount_transform,
)
from agv_slam.pose_trail import PoseTrail
from agv_slam.slam_config import SlamConfig
from agv_slam.slam_pipeline import SlamPipeline

NODE_NAME = "ekf_slam"


def odometry_from_estimate(est: PoseEstimate, map_frame: str = FRAME_MAP,
                           base_frame: str = FRAME_BASE_LINK) -> Odometry:
    """/slam/odom message of an estimate (map → base_link)."""
    return make_odometry(est.stamp_ns, map_frame, base_frame, est.pose, est.covariance,
                         est.linear_velocity, est.angular_velocity)


def odometry_bytes(est: PoseEstimate, map_frame: str = FRAME_MAP,
                   base_frame: str = FRAME_BASE_LINK) -> bytes:
    """What the node publishes on /slam/odom: the CDR bytes of ``odometry_from_estimate``."""
    return encode_planar_odometry(est.stamp_ns, map_frame, base_frame, est.pose, est.covariance,
                                  est.linear_velocity, est.angular_velocity)


def landmarks_message(pipe: SlamPipeline) -> PoseArray:
    """/slam/landmarks: the confirmed landmarks in map, stamped with the last map change."""
    pts, _ = pipe.landmark_map()
    return make_landmark_array(make_header(pipe.map_stamp_ns, pipe.config.robot.map_frame), pts)


def landmarks_bytes(pipe: SlamPipeline) -> bytes:
    """What the node publishes on /slam/landmarks: the CDR bytes of ``landmarks_message``."""
    pts, _ = pipe.landmark_map()
    return encode_point_array(pipe.map_stamp_ns, pipe.config.robot.map_frame, pts)


class EkfSlamNode(Node):
    """EKF-SLAM from wheel encoders and landmark detections (see docs/design.md)."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self._binding = ConfigBinding(self, SlamConfig, on_change=self._on_config)
        cfg = self._binding.config
        self._pipe = SlamPipeline(cfg, start_map=self._load_start_map(cfg))
        self._relocalizations = 0
        self._warner = ThrottledWarner(self)
        self._map_gate = MapPublishGate(1.0 / cfg.outputs.publish_rate_hz)
        self._resets = 0
        # /slam/path is encoded from the trail's arrays (cdr.encode_path; its cost:
        # docs/design.md, ekf_node.py)
        self._path = PoseTrail(cfg.outputs.path_max_length)
        self._last: PoseEstimate | None = None
        self._pub_odom = self.create_publisher(Odometry, node_topic(TOPIC_SLAM_ODOM),
                                               qos_for_topic(TOPIC_SLAM_ODOM))
        self._pub_lms = self.create_publisher(PoseArray, node_topic(TOPIC_SLAM_LANDMARKS),
                                              qos_for_topic(TOPIC_SLAM_LANDMARKS))
        self._pub_markers = self.create_publisher(MarkerArray, node_topic(TOPIC_SLAM_MARKERS),
                                                  qos_for_topic(TOPIC_SLAM_MARKERS))
        self._pub_path = self.create_publisher(Path, node_topic(TOPIC_SLAM_PATH),
                                               qos_for_topic(TOPIC_SLAM_PATH))
        self._pub_status = self.create_publisher(DiagnosticStatus, node_topic(TOPIC_SLAM_STATUS),
                                                 qos_for_topic(TOPIC_SLAM_STATUS))
        self._health_key: tuple[DiagnosticLevel, str] | None = None
        self._pub_tf, self._pub_tf_static = self._tf_publishers(cfg)
        self._publish_laser_tf()
        self._pub_footprint = self.create_publisher(  # latched, for viewers (Foxglove, RViz)
            Marker, node_topic(TOPIC_ROBOT_FOOTPRINT), qos_for_topic(TOPIC_ROBOT_FOOTPRINT))
        self._pub_footprint.publish(make_footprint_marker(
            0, cfg.robot.base_frame, robot.LENGTH_M, robot.WIDTH_M, robot.HEIGHT_M))
        # both inputs raw, read by agv_msgs_py.cdr (rclpy for bytes it does not handle)
        js_sub = self.create_subscription(JointState, node_topic(TOPIC_JOINT_STATES),
                                          self._on_joint_states,
                                          qos_for_topic(TOPIC_JOINT_STATES), raw=True)
        lm_sub = self.create_subscription(PoseArray, node_topic(TOPIC_LANDMARKS),
                                          self._on_landmarks, qos_for_topic(TOPIC_LANDMARKS),
                                          raw=True)
        self._read_js = RawReader[CdrJointState](self._warner, js_sub.topic_name, JointState,
                                                 decode_joint_state, cdr_joint_state)
        self._read_lm = RawReader[CdrPoseArray](self._warner, lm_sub.topic_name, PoseArray,
                                                decode_pose_array, cdr_pose_array)
        self._diag = NodeDiagnostics(self, cfg.diagnostics, self._estimator_diagnostics)
        self._diag_js = self._diag.monitor(js_sub.topic_name)
        self._diag_lm = self._diag.monitor(lm_sub.topic_name)
        self.create_timer(1.0 / cfg.outputs.publish_rate_hz, self._on_timer)
        self.create_service(Trigger, SERVICE_RESET, self._on_reset)
        ip_sub = self.create_subscription(PoseWithCovarianceStamped,
                                          node_topic(TOPIC_INITIAL_POSE), self._on_initial_pose,
                                          qos_for_topic(TOPIC_INITIAL_POSE))
        self._initial_pose_topic = ip_sub.topic_name
        self.create_service(Trigger, "~/save_map", self._on_save_map)
        start = (f"at ({cfg.initial_x_m:.3f}, {cfg.initial_y_m:.3f}, {cfg.initial_yaw_rad:.3f})"
                 if self._pipe.localized else "relocalizing from the first scans")
        what = (f"{cfg.mode} on {cfg.map.file} ({self._pipe.ekf.n_landmarks} landmarks)"
                if cfg.map.file else "mapping from scratch")
        self.get_logger().info(
            f"EKF-SLAM from {TOPIC_JOINT_STATES} ({cfg.robot.left_wheel_joint}, "
            f"{cfg.robot.right_wheel_joint}) and {TOPIC_LANDMARKS}; {what}, starting {start}")

    def _load_start_map(self, cfg: SlamConfig) -> LandmarkMap | None:
        """The map of ``map_file`` (None if unset); a bad file refuses the start (exit 2)."""
        if not cfg.map.file:
            return None
        try:
            m = load_map(cfg.map.file)
        except MapFileError as exc:
            raise ConfigError("map.file", str(exc)) from None
        if m.frame_id != cfg.robot.map_frame:
            raise ConfigError("map.file", f"{cfg.map.file}: frame_id {m.frame_id!r}, this node "
                              f"estimates in {cfg.robot.map_frame!r}")
        for diff in parameter_differences(m, map_parameters(cfg)):
            self.get_logger().warning(f"map {cfg.map.file} was built with other parameters: "
                                      f"{diff}")
        return m

    def save_map_now(self) -> pathlib.Path:
        """Write the current map to ``map.save_file`` (or ``map.file``); MapFileError if
        neither is set or the file cannot be written."""
        cfg = self._binding.config
        path = cfg.map.save_file or cfg.map.file
        if not path:
            raise MapFileError("map.save_file", "no path: set map.save_file or map.file")
        return save_map(self._pipe.current_map(), path)

    def _on_save_map(self, request: Trigger.Request, response: Trigger.Response
                     ) -> Trigger.Response:
        try:
            path = self.save_map_now()
        except MapFileError as exc:
            response.success, response.message = False, str(exc)
            self.get_logger().error(f"~/save_map: {exc}")
            return response
        response.success = True
        response.message = f"{path} ({self._pipe.ekf.n_landmarks} landmarks)"
        self.get_logger().info(f"map saved to {response.message}")
        return response

    def _on_initial_pose(self, msg: PoseWithCovarianceStamped) -> None:
        """A start pose in map (RViz "2D Pose Estimate", AMCL's /initialpose)."""
        map_frame = self._binding.config.robot.map_frame
        if msg.header.frame_id not in ("", map_frame):
            self._warner.warn("initial_pose_frame", f"ignored {self._initial_pose_topic} in "
                              f"frame '{msg.header.frame_id}', expected '{map_frame}'")
            return
        pose = pose_to_pose2d(msg.pose.pose)
        c6 = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
        cov = c6[np.ix_((0, 1, 5), (0, 1, 5))]
        if not np.any(cov):  # no covariance given: the initial_sigma_* parameters
            cov = self._binding.config.initial_covariance()
        if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(cov))
                and np.all(np.linalg.eigvalsh(0.5 * (cov + cov.T)) >= 0.0)):
            self._warner.warn("initial_pose_invalid", f"ignored {TOPIC_INITIAL_POSE}: pose or "
                              "covariance not finite / not positive semi-definite")
            return
        if self._pipe.set_pose(pose, cov):
            what = ("pose set" if self._pipe.localized else
                    "too wide to track from, relocalizing within its covariance")
            self.get_logger().info(f"{TOPIC_INITIAL_POSE} ({pose[0]:.3f}, {pose[1]:.3f}, "
                                   f"{pose[2]:.3f}): {what}")
        else:
            self._warner.warn("initial_pose_mapping", f"ignored {TOPIC_INITIAL_POSE}: mapping "
                              "mode anchors the map at the start pose (use mode localization)")

    def destroy_node(self) -> None:
        if self._binding.config.map.save_file:
            try:
                path = self.save_map_now()
                self.get_logger().info(f"map saved on shutdown to {path}")
            except MapFileError as exc:
                self.get_logger().error(f"saving the map on shutdown failed: {exc}")
        super().destroy_node()

    @property
    def pipeline(self) -> SlamPipeline:
        return self._pipe

    def _tf_publishers(self, cfg: SlamConfig) -> tuple[Any, Any]:
        """/tf and /tf_static publishers as the parameters ask (None where not published)."""
        if not (cfg.outputs.publish_tf or cfg.outputs.publish_laser_tf):
            return None, None
        if not tf_message_available():
            self.get_logger().warning(
                "tf2_msgs is not importable: no /tf, /tf_static (source a ROS install or run "
                "`make build`, which generates it)")
            return None, None
        from tf2_msgs.msg import TFMessage

        return ((self.create_publisher(TFMessage, node_topic(TOPIC_TF), qos_for_topic(TOPIC_TF))
                 if cfg.outputs.publish_tf else None),
                (self.create_publisher(TFMessage, node_topic(TOPIC_TF_STATIC), qos_for_topic(TOPIC_TF_STATIC))
                 if cfg.outputs.publish_laser_tf else None))

    def _publish_laser_tf(self) -> None:
        """base_link → laser on /tf_static (transient-local: late joiners get it too)."""
        if self._pub_tf_static is not None:
            stamp = self.get_clock().now().nanoseconds
            self._pub_tf_static.publish(make_tf_message(
                [laser_mount_transform(self._binding.config, stamp)]))

    def _on_config(self, cfg: SlamConfig) -> None:
        mount = laser_mount_transform(self._pipe.config).pose
        self._pipe.set_config(cfg)
        if laser_mount_transform(cfg).pose != mount:
            self._publish_laser_tf()
        if self._path.max_length != cfg.outputs.path_max_length:
            self._path.resize(cfg.outputs.path_max_length)

    def _flush_warnings(self) -> None:
        for cause, message in self._pipe.drain_warnings():
            self._warner.warn(cause, message)
        health = self._pipe.health()
        if (health.level, health.cause) != self._health_key:
            self._publish_status(health)
        if self._pipe.stats.resets != self._resets:
            self._resets = self._pipe.stats.resets
            self._path.clear()

    def _publish_map_if_changed(self) -> None:
        if self._map_gate.due(self._pipe):
            self._pub_lms.publish(landmarks_bytes(self._pipe))

    def _on_joint_states(self, data: bytes) -> None:
        cfg = self._binding.config
        js = self._read_js(data)
        if js is None:  # neither decoder could read it (warned)
            self._diag.unreadable(self._diag_js)
            return
        self._diag.received(self._diag_js, js.header)
        try:
            ws = wheel_state_from(js.header.stamp_ns, js.name, js.position, js.velocity,
                                  cfg.robot.left_wheel_joint, cfg.robot.right_wheel_joint)
        except ConversionError as exc:
            self._diag_js.dropped += 1
            self._warner.warn("bad_joint_states", f"skipping joint_states: {exc}")
            return
        est = self._pipe.on_wheel_state(ws.stamp_ns, ws.left_position, ws.right_position,
                                        ws.left_velocity, ws.right_velocity)
        self._flush_warnings()
        if est is not None:
            self._publish_estimate(est)
        self._publish_map_if_changed()

    def _on_landmarks(self, data: bytes) -> None:
        lms = self._read_lm(data)
        if lms is None:  # neither decoder could read it (warned)
            self._diag.unreadable(self._diag_lm)
            return
        self._diag.received(self._diag_lm, lms.header)
        try:
            pts = detections_in_laser_frame(lms.points_xy(), lms.header.frame_id,
                                            self._binding.config)
        except FrameError as exc:
            self._diag_lm.dropped += 1
            self._warner.warn("wrong_frame", f"skipping landmarks: {exc}")
            return
        self._pipe.on_landmarks(lms.header.stamp_ns, pts)
        est = self._pipe.released_estimate()  # the joint state's pose held for this detection
        if est is not None:
            self._publish_estimate(est)
        self._flush_warnings()
        self._publish_map_if_changed()

    def _publish_estimate(self, est: PoseEstimate) -> None:
        """/slam/odom and /tf of one joint-state stamp (once per stamp: tf2 drops repeats);
        nothing while a localization has no pose yet (as AMCL before its first pose)."""
        if not self._pipe.localized:
            return
        loc = self._pipe.ekf
        if loc.relocalizations != self._relocalizations:
            self._relocalizations = loc.relocalizations
            scans, dt = loc.relocalization_time or (0, 0.0)
            self.get_logger().info(f"relocalized at ({est.pose[0]:.3f}, {est.pose[1]:.3f}, "
                                   f"{est.pose[2]:.3f}) from the rods in view, {scans} scans "
                                   f"and {dt:.2f} s after the first one without a pose")
        rd = self._binding.config.robot
        self._pub_odom.publish(odometry_bytes(est, rd.map_frame, rd.base_frame))
        if self._pub_tf is not None:
            self._pub_tf.publish(encode_tf_message(estimate_transforms(est, self._binding.config)))
        self._remember(est)

    def _remember(self, est: PoseEstimate) -> None:
        self._last = est
        self._path.add(est.stamp_ns, est.pose, self._binding.config.outputs.path_min_spacing_m)

    def _publish_status(self, health: Health) -> None:
        """/slam/status (DiagnosticStatus): on every change of level or cause, and per timer."""
        self._health_key = (health.level, health.cause)
        if health.level >= DiagnosticLevel.WARN:
            self._warner.warn(health.cause, health.message)
        st = self._pipe.stats
        self._pub_status.publish(make_diagnostic_status(
            int(health.level), NODE_NAME, health.message, values={
                "cause": health.cause, "nis_mean": f"{health.nis_mean:.3f}",
                "nis_bound": f"{health.nis_bound:.3f}", "late_share": f"{health.late_share:.3f}",
                "landmarks": self._pipe.ekf.n_landmarks, "late_detections": st.late_detections,
                "detections_applied": st.detections_applied, "resets": st.resets,
                "estimates_held": st.estimates_held, "held_superseded": st.held_superseded,
                "mode": self._binding.config.mode, "localized": self._pipe.localized,
                **{k: f"{v:.6f}" for k, v in self._pipe.odometry_calibration().items()}}))

    def _estimator_diagnostics(self, now_s: float) -> list[TaskStatus]:
        """The ``ekf_slam: estimator`` status; the inputs' late counts from the pipeline."""
        st = self._pipe.stats
        self._diag_js.late = st.late_wheel_states
        self._diag_lm.late = st.late_detections
        health = self._pipe.health()
        return [summary_status(
            status_name(self.get_name(), "estimator"), health.level,
            health.message if health.level else "ok", {
                "state": "lost" if health.cause == "lost" else (health.cause or "ok"),
                "nis_mean": health.nis_mean, "nis_bound": health.nis_bound,
                "consistent": health.cause != "inconsistent",
                "landmarks": self._pipe.ekf.n_landmarks, "late_share": health.late_share,
                "late_detections": st.late_detections,
                "detections_applied": st.detections_applied, "resets": st.resets,
                "map_frame": self._binding.config.robot.map_frame})]

    def _on_reset(self, _request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        """~/reset: empty map, robot at the initial_* pose, as a fresh start (same map frame
        only if the AGV stands at that pose)."""
        cfg = self._binding.config
        n = self._pipe.ekf.n_landmarks
        self._pipe.reset("reset service")
        self._last = None
        self._flush_warnings()  # logs the reset, clears the path, publishes /slam/status
        self._publish_map_if_changed()  # the empty map, at once
        response.success = True
        response.message = (f"map of {n} landmarks cleared; pose restarted at "
                            f"({cfg.initial_x_m:.3f}, {cfg.initial_y_m:.3f}, "
                            f"{cfg.initial_yaw_rad:.3f})")
        return response

    def _on_timer(self) -> None:
        self._publish_status(self._pipe.health())
        if self._last is None:
            return
        stamp = self._last.stamp_ns
        map_frame = self._binding.config.robot.map_frame
        if len(self._path):
            self._pub_path.publish(encode_path(stamp, map_frame, self._path.stamps_ns,
                                               self._path.poses))
        pts, covs = self._pipe.landmark_map()
        self._pub_markers.publish(make_landmark_markers(
            stamp, map_frame, pts, covs, n_sigma=self._binding.config.outputs.marker_n_sigma,
            namespace="slam_landmarks", rod_diameter_m=robot.ROD_DIAMETER_M))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ekf_slam``."""
    return run_node(EkfSlamNode, executable=NODE_NAME, description=__doc__ or "",
                    configs=[SlamConfig], argv=args)


if __name__ == "__main__":
    raise SystemExit(main())
