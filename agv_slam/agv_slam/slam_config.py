"""Parameters of the ``ekf_slam`` node, shared by the EKF core, the pipeline and ``slam_offline``.

Pure Python (no rclpy): the node declares every field as a ROS parameter through
``agv_msgs_py.parameters.ConfigBinding``; ``slam_offline`` and the tests build it
from the ``ekf_slam`` section of a ROS params YAML with ``config_from_mapping``.
Shipped defaults: ``agv_slam/config/ekf_slam.yaml``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from agv_msgs_py.config import ConfigError, param, validate_fields
from agv_msgs_py.diagnostics import DiagnosticsConfig
from agv_msgs_py.robot import MAX_WHEEL_SPEED_RAD_S
from agv_msgs_py.robot_description import RobotDescription
from agv_slam.association import AssociationParams
from agv_slam.chi2 import chi2_quantile_even_dof
from agv_slam.landmark_evidence import EvidenceConfig


@dataclass(frozen=True)
class SlamConfig:
    """Everything ``ekf_slam`` can be told: geometry, noise, association, timing, outputs."""

    # --- the robot: wheels, joints, laser mount (robot.* parameters) -----------------------
    robot: RobotDescription = field(default_factory=RobotDescription)
    diagnostics: DiagnosticsConfig = field(default_factory=DiagnosticsConfig)
    # --- noise ---------------------------------------------------------------------------
    wheel_noise_var_per_rad: float = param(
        2.5e-4, "Variance of a wheel-angle increment per radian turned [rad^2/rad] "
        "(random walk: independent of the joint-state rate)", min=0.0, max=1.0)
    wheel_noise_floor_rad: float = param(
        5e-4, "Standard deviation floor of every wheel-angle increment [rad]", min=0.0, max=1.0)
    range_sigma_m: float = param(0.015, "Landmark range standard deviation [m]",
                                 min=1e-5, max=10.0)
    bearing_sigma_rad: float = param(0.005, "Landmark bearing standard deviation [rad]",
                                     min=1e-6, max=1.0)
    # --- online odometry calibration (3 states after the pose) -------------------------
    calibrate_odometry: bool = param(
        False, "Estimate scale factors of the left and right wheel radii and of the wheel "
        "separation (1 = the robot.* values) as three more states after the pose, observed "
        "through the landmarks", read_only=True)
    calibration_initial_sigma: float = param(
        0.01, "Initial standard deviation of each odometry scale factor (0.01 = 1 %)",
        min=1e-6, max=0.5, read_only=True)
    calibration_random_walk_sigma: float = param(
        1e-4, "Random walk of each odometry scale factor: standard deviation per square "
        "root of the metres rolled by the wheels [1/sqrt(m)] (wear, load, tyre pressure)",
        min=0.0, max=0.1)
    joseph_update: bool = param(
        False, "Joseph-form covariance update (robust to gain errors, ~2x the cost of the "
        "default symmetric downdate P - F F^T)")
    # --- data association -------------------------------------------------------------------
    association_gate_chi2: float = param(
        chi2_quantile_even_dof(0.99, 2),
        "Mahalanobis gate (chi^2, 2 dof) to associate a detection with a landmark",
        min=0.1, max=1e4)
    new_landmark_chi2: float = param(
        30.0, "A detection farther than this (chi^2, 2 dof) from every landmark is a new "
        "candidate; between the gate and this it is ambiguous and discarded", min=0.1, max=1e6)
    min_landmark_separation_m: float = param(
        0.1, "A new candidate closer than this to a landmark is discarded, and two landmarks "
        "that converge closer than this are merged (no duplicates) [m]", min=0.0, max=10.0)
    association_method: str = param(
        "jcbb", "One-to-one association per scan: 'jcbb' (joint compatibility branch and "
        "bound: the largest set of pairings whose joint NIS passes chi^2(2k) at the gate's "
        "confidence) or 'nn' (nearest neighbour, individual gates)", choices=("jcbb", "nn"))
    jcbb_max_pairs: int = param(
        60, "More individually compatible (detection, landmark) pairs than this in one scan: "
        "nearest neighbour instead of JCBB (bounds the cost)", min=1, max=100000)
    jcbb_max_nodes: int = param(
        2000, "Branch-and-bound nodes per scan; once spent, JCBB keeps the best hypothesis "
        "found so far", min=1, max=10_000_000)
    jcbb_unique: bool = param(
        False, "JCBB leaves out a pairing the scan does not decide: another compatible "
        "landmark could take the detection's place with the hypothesis still jointly "
        "compatible (one detection, two landmarks in its gate); counted ambiguous")
    batch_update: bool = param(
        True, "All matched observations of a scan in one stacked update (one pass over P), "
        "the joint gate re-checked; false: one observation at a time, each re-linearized and "
        "re-gated (the reference)")
    # --- landmarks: visibility, existence (agv_slam.landmark_evidence) ------------------
    landmarks: EvidenceConfig = field(default_factory=EvidenceConfig)
    visibility_half_fov_rad: float = param(
        1.48, "A landmark is predicted visible within this bearing of the laser's axis (and "
        "in the ranges of landmarks.range_edges_m) [rad]", min=0.0, max=math.pi)
    occlusion_radius_m: float = param(
        0.05, "A nearer landmark closer than this to the line of sight hides a landmark "
        "(discs of this radius around both) [m]", min=0.0, max=10.0)
    tentative_radius_m: float = param(0.15, "Radius matching a detection to a candidate [m]",
                                      min=1e-3, max=10.0)
    tentative_timeout_s: float = param(2.0, "A candidate not sighted for this long is dropped "
                                       "[s]", min=0.0, max=1e4)
    tentative_min_span_s: float = param(
        0.0, "A candidate enters the map only once its sightings span this long: a walking "
        "person's legs stay put for a fraction of a second, a rod for as long as it is in "
        "view (0: any) [s]", min=0.0, max=1e4)
    tentative_max_speed_m_s: float = param(
        0.0, "... and only while the least-squares line through its sightings moves slower "
        "than this (a moving object's sightings drift; 0: not checked) [m/s]", min=0.0,
        max=100.0)
    max_landmarks: int = param(1000, "Landmarks the state may hold (more are refused)",
                               min=1, max=100000, read_only=True)
    initial_landmark_capacity: int = param(32, "Preallocated landmark slots (grows x2)",
                                           min=1, max=100000, read_only=True)
    compressed_ekf: bool = param(
        False, "Mapping mode: a compressed EKF (exact, Guivant & Nebot): every step on the "
        "robot and the landmarks within compressed_active_radius_m, the rest of the map "
        "brought up to date when the robot leaves that area; association runs over the "
        "active area only",
        read_only=True)
    compressed_active_radius_m: float = param(
        12.0, "Active area of the compressed EKF: landmarks within this distance of the robot "
        "at a switch [m]", min=0.1, max=1e4, read_only=True)
    compressed_switch_distance_m: float = param(
        3.0, "... a switch (global update, new area) once the robot is this far from the "
        "area's centre [m]", min=0.01, max=1e4, read_only=True)
    compressed_reach_m: float = param(
        9.0, "... or once a landmark outside the area is within this distance of the robot "
        "(the detector's range plus a margin; at most compressed_active_radius_m) [m]",
        min=0.1, max=1e4, read_only=True)
    # --- initial pose (the map frame is anchored here) -------------------------------------
    initial_x_m: float = param(0.0, "Initial x in map [m]", min=-1e6, max=1e6, read_only=True)
    initial_y_m: float = param(0.0, "Initial y in map [m]", min=-1e6, max=1e6, read_only=True)
    initial_yaw_rad: float = param(0.0, "Initial yaw in map [rad]", min=-math.pi, max=math.pi,
                                   read_only=True)
    initial_sigma_xy_m: float = param(1e-3, "Initial position standard deviation [m]",
                                      min=0.0, max=1e3, read_only=True)
    initial_sigma_yaw_rad: float = param(1e-3, "Initial yaw standard deviation [rad]",
                                         min=0.0, max=math.pi, read_only=True)
    # --- maps and localization (agv_slam.map_file, localization, relocalization) ----------
    mode: str = param(
        "mapping", "'mapping': landmarks and robot estimated (EKF-SLAM, from map_file if set); "
        "'localization': map_file fixed, only the robot estimated (no new landmarks)",
        choices=("mapping", "localization"), read_only=True)
    map_file: str = param("", "Landmark map (YAML, docs/maps.md) loaded at start ('': none; "
                          "required in localization mode)", read_only=True)
    save_map_file: str = param("", "Where ~/save_map and the save on shutdown write ('': "
                               "map_file)")
    save_map_on_shutdown: bool = param(False, "Save the map when the node shuts down")
    initial_pose_known: bool = param(
        True, "Localization: start at initial_* (true) or relocalize globally from the first "
        "scans (false; also after /initialpose is lost)", read_only=True)
    localization_landmark_covariance: bool = param(
        True, "Localization: add each map landmark's 2x2 covariance to its innovation "
        "covariance (false: the map is taken as exact)")
    relocalize_after_missed_scans: int = param(
        50, "Localization: scans in a row with >= 2 landmarks predicted visible and none "
        "matched after which the pose is lost and relocalized globally (0: never)",
        min=0, max=1_000_000)
    relocalization_min_matches: int = param(
        3, "Detections a relocalized pose must explain (chi^2-verified)", min=3, max=1000)
    relocalization_ambiguity_margin: int = param(
        1, "The best pose's score (matches - landmarks predicted visible but not detected) "
        "must beat every distinct other pose by this", min=1, max=1000)
    relocalization_confirmations: int = param(
        5, "Scans that must confirm a relocalized pose before it is taken: the one that found "
        "it, then scans tracked from it that each match >= relocalization_min_matches "
        "landmarks (one that does not drops it)", min=1, max=1000)
    recover_when_lost: bool = param(
        True, "Mapping: a filter whose map stopped matching (lost by match starvation) "
        "relocalizes against its own map from the next scans (relocalization_* parameters) "
        "and re-seats the robot pose; the map is kept, not updated meanwhile (false: stays "
        "lost until ~/reset)")
    relocalization_prior_sigma_xy_m: float = param(
        0.0, "Relocalization prior: position within this sigma of initial_x/y_m (0: unknown) "
        "[m]", min=0.0, max=1e6)
    relocalization_prior_sigma_yaw_rad: float = param(
        0.0, "Relocalization prior: yaw within this sigma of initial_yaw_rad (0: unknown; a "
        "point-symmetric rod layout needs it) [rad]", min=0.0, max=10.0)
    # --- timing policy (see agv_slam.slam_pipeline) -----------------------------------------
    detection_latency_s: float = param(
        0.1, "Detections stamped up to this long before the newest joint state are still "
        "applied at their own stamp (older ones are dropped as late); joint states older than "
        "this behind the newest are committed [s]", min=0.0, max=10.0, read_only=True)
    max_predict_step_s: float = param(0.1, "A longer joint-state gap is predicted in steps [s]",
                                      min=1e-3, max=10.0)
    max_plausible_wheel_speed_rad_s: float = param(
        2.0 * MAX_WHEEL_SPEED_RAD_S,
        "A wheel increment faster than this is an encoder reset/jump: resync [rad/s]",
        min=0.1, max=1e4)
    time_jump_reset_s: float = param(
        1.0, "A joint state older than the newest by more than this resets the filter "
        "(bag loop); a smaller step back is dropped as late [s]", min=1e-3, max=1e6)
    # --- consistency monitor (agv_slam.consistency; /slam/status) ---------------------------
    nis_window: int = param(50, "Landmark updates in the windowed NIS test", min=2, max=100000)
    nis_min_updates: int = param(20, "Updates the window needs before it is judged", min=1,
                                 max=100000)
    nis_probability: float = param(0.999, "Quantile of chi^2(2 n) above which the window's NIS "
                                   "sum means inconsistent (status ERROR)", min=0.5, max=0.999999)
    lost_covariance_trace_m2: float = param(1.0, "Robot position covariance trace above which "
                                            "the filter is lost (status ERROR) [m^2]", min=0.0)
    late_share_warn: float = param(0.2, "Share of the window's detections dropped as late above "
                                   "which the status warns that the machine cannot keep up",
                                   min=0.0, max=1.0)
    match_window: int = param(3, "Detection sets in the match-starvation test", min=1,
                              max=100000)
    match_established_min: int = param(
        10, "Scans a landmark must have been matched in to count as established in the "
        "match-starvation test (landmarks mapped since a kidnap are not)", min=1,
        max=10_000_000)
    match_min_visible: int = param(
        6, "Established landmarks predicted visible over the match window (summed) before "
        "it is judged", min=1, max=10_000_000)
    min_match_share: float = param(
        0.1, "Below this share of the established landmarks predicted visible matched over "
        "the window the filter is lost (status ERROR, latched until a reset or relocalization: "
        "the map is not where the filter thinks it is, e.g. after a kidnap; 0: never)", min=0.0, max=1.0)
    freeze_map_on_error: bool = param(True, "No new landmarks enter the map while the status is "
                                      "ERROR (an inconsistent or lost filter would map ghosts)")
    # --- outputs (node) ---------------------------------------------------------------------
    path_max_length: int = param(2000, "Poses kept in /slam/path", min=2, max=1_000_000)
    path_min_spacing_m: float = param(0.05, "Distance between stored path poses [m]",
                                      min=0.0, max=100.0)
    publish_rate_hz: float = param(2.0, "Rate of /slam/path and /slam/markers [Hz]",
                                   min=0.1, max=100.0, read_only=True)
    marker_n_sigma: float = param(2.0, "Landmark ellipses in /slam/markers [sigma]",
                                  min=0.1, max=10.0)
    # --- transforms (REP 105; docs/tf.md) ---------------------------------------------------
    publish_tf: bool = param(
        True, "Publish map -> odom (the SLAM correction) and odom -> base_link (dead "
        "reckoning) on /tf at every joint state; turn the base controller's odom TF off",
        read_only=True)
    publish_laser_tf: bool = param(
        True, "Publish base_link -> laser_frame on /tf_static from laser_mount_* (false when "
        "robot_state_publisher publishes it from a URDF)", read_only=True)
    transform_tolerance_s: float = param(
        0.1, "map -> odom is stamped this long after its estimate (future-dated, as "
        "slam_toolbox's transform_timeout) so that lookups up to that much after the "
        "newest joint state succeed [s]", min=0.0, max=10.0)

    @property
    def visibility_max_range_m(self) -> float:
        """Farthest range at which a landmark is predicted visible: the detection profile's
        last edge [m]."""
        return self.landmarks.max_range_m

    @property
    def visibility_min_range_m(self) -> float:
        """Nearest range at which a landmark is predicted visible: its first edge [m]."""
        return self.landmarks.min_range_m

    @property
    def association(self) -> AssociationParams:
        """The association parameters, as :func:`agv_slam.association.associate_scan`
        takes them."""
        return AssociationParams(self.association_method, self.association_gate_chi2,
                                 self.new_landmark_chi2, self.jcbb_max_pairs,
                                 self.jcbb_max_nodes, self.jcbb_unique)

    def __post_init__(self) -> None:
        validate_fields(self)
        if self.new_landmark_chi2 <= self.association_gate_chi2:
            raise ConfigError("new_landmark_chi2",
                              f"{self.new_landmark_chi2} must exceed association_gate_chi2 "
                              f"{self.association_gate_chi2}")
        if self.nis_min_updates > self.nis_window:
            raise ConfigError("nis_min_updates", f"exceeds nis_window {self.nis_window}")
        if self.mode == "localization" and not self.map_file:
            raise ConfigError("map_file", "localization mode needs a map file")
        if self.compressed_reach_m > self.compressed_active_radius_m:
            raise ConfigError("compressed_reach_m",
                              f"exceeds compressed_active_radius_m "
                              f"{self.compressed_active_radius_m}")
        if self.initial_landmark_capacity > self.max_landmarks:
            raise ConfigError("initial_landmark_capacity",
                              f"exceeds max_landmarks {self.max_landmarks}")
