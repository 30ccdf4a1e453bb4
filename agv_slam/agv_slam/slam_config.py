"""Parameters of the ``ekf_slam`` node, shared by the EKF core, the pipeline and ``slam_offline``.

Pure Python (no rclpy): the node declares every ``param()`` field as a ROS parameter
through ``agv_msgs_py.parameters.ConfigBinding``; ``slam_offline`` and the tests build it
from the ``ekf_slam`` section of a ROS params YAML with ``config_from_mapping``. Shipped
defaults: ``agv_slam/config/ekf_slam.yaml``. The parameters come in sections (``noise.*``,
``association.*``, ``landmarks.*``, ``map.*``, ``timing.*``, ``consistency.*``,
``outputs.*``, and the shared ``robot.*`` and ``diagnostics.*``); a field without ``param()``
is a constant of the code (a params file may not set it; its value and origin:
``docs/design.md``, "the ekf_slam configuration"), and the compressed EKF's area is derived
(``CompressedConfig``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from agv_msgs_py.config import ConfigError, param, validate_fields
from agv_msgs_py.diagnostics import DiagnosticsConfig
from agv_msgs_py.robot import MAX_WHEEL_SPEED_RAD_S
from agv_msgs_py.robot_description import RobotDescription
from agv_slam.association import AssociationConfig
from agv_slam.landmark_evidence import LandmarksConfig

#: Constants that are not parameters; each is described where it is used and measured in
#: ``docs/design.md``.
CALIBRATION_RANDOM_WALK_SIGMA = 1e-4  # [1/sqrt(m)]
RELOCALIZATION_MIN_MATCHES = 3
RELOCALIZATION_AMBIGUITY_MARGIN = 1
RELOCALIZATION_CONFIRMATIONS = 5
WHEEL_FLOOR_RAD = 5e-4  # [rad]
COMPRESSED_REACH_MARGIN_M = 1.5  # [m] beyond the farthest predicted-visible range
COMPRESSED_SWITCH_M = 3.0  # [m] (with a 7.5 m profile: a 12 m area, reach 9 m)
MAX_PREDICT_STEP_S = 0.1  # [s]
TIME_JUMP_RESET_S = 1.0  # [s]
NIS_WINDOW = 50
NIS_MIN_UPDATES = 20
NIS_PROBABILITY = 0.999
LATE_SHARE_WARN = 0.2
MATCH_ESTABLISHED_MIN = 10
PATH_MAX_LENGTH = 2000
PATH_MIN_SPACING_M = 0.05  # [m]


@dataclass(frozen=True)
class NoiseConfig:
    """The ``noise.*`` parameters: the motion (paper Eq. 7) and observation (Eq. 8) noise, and
    the odometry calibration states."""

    wheel_var_per_rad: float = param(
        2.5e-4, "Variance of a wheel-angle increment per radian turned [rad^2/rad] "
        "(random walk: independent of the joint-state rate)", min=0.0, max=1.0)
    range_sigma_m: float = param(0.015, "Landmark range standard deviation [m]",
                                 min=1e-5, max=10.0)
    bearing_sigma_rad: float = param(0.005, "Landmark bearing standard deviation [rad]",
                                     min=1e-6, max=1.0)
    calibrate_odometry: bool = param(
        False, "Estimate scale factors of the left and right wheel radii and of the wheel "
        "separation (1 = the robot.* values) as three more states after the pose, observed "
        "through the landmarks", read_only=True)
    calibration_initial_sigma: float = param(
        0.01, "Initial standard deviation of each odometry scale factor (0.01 = 1 %)",
        min=1e-6, max=0.5, read_only=True)
    # --- not parameters (docs/design.md, "the ekf_slam configuration") ---------------------
    #: standard deviation floor of every wheel-angle increment [rad]: about the quantization
    #: of the difference of two encoder readings (2 pi / 4096 ticks / sqrt(6) = 6.3e-4 rad)
    wheel_floor_rad: float = WHEEL_FLOOR_RAD
    #: random walk of each scale factor per square root of the metres rolled [1/sqrt(m)]
    #: (wear, load, tyre pressure)
    calibration_random_walk_sigma: float = CALIBRATION_RANDOM_WALK_SIGMA

    def __post_init__(self) -> None:
        validate_fields(self)


@dataclass(frozen=True)
class MapConfig:
    """The ``map.*`` parameters: the map file, localization on it, relocalization."""

    file: str = param("", "Landmark map (YAML, docs/maps.md) loaded at start ('': none; "
                      "required in localization mode)", read_only=True)
    save_file: str = param("", "Where the map is saved when the node shuts down and by "
                           "~/save_map (slam_offline: at the end of the bag); '': not saved "
                           "on shutdown, ~/save_map writes map.file")
    recover_when_lost: bool = param(
        True, "Mapping: a filter whose map stopped matching (lost by match starvation) "
        "relocalizes against its own map from the next scans and re-seats the robot pose; "
        "the map is kept, not updated meanwhile (false: stays lost until ~/reset)")
    # --- not parameters (docs/design.md, "Maps and relocalization") ------------------------
    #: localization adds each map landmark's 2x2 covariance to its innovation covariance
    landmark_covariance: bool = True
    #: detections a relocalized pose must explain (chi^2-verified)
    relocalization_min_matches: int = RELOCALIZATION_MIN_MATCHES
    #: the best pose's score (matches - landmarks predicted visible but not detected) must
    #: beat every distinct other pose by this
    relocalization_ambiguity_margin: int = RELOCALIZATION_AMBIGUITY_MARGIN
    #: scans that must confirm a relocalized pose before it is taken (the one that found it,
    #: then scans tracked from it that each match >= relocalization_min_matches landmarks)
    relocalization_confirmations: int = RELOCALIZATION_CONFIRMATIONS

    def __post_init__(self) -> None:
        validate_fields(self)


@dataclass(frozen=True)
class CompressedConfig:
    """The active area of ``estimator: compressed_ekf`` (Guivant & Nebot), derived from the
    sensor's range: no parameters (docs/design.md, "the ekf_slam configuration")."""

    #: a switch (the global update, a new area) once a landmark outside the area is within
    #: the sensor's farthest range plus this of the robot [m]
    reach_margin_m: float = COMPRESSED_REACH_MARGIN_M
    #: ... or once the robot is this far from the area's centre [m]
    switch_distance_m: float = COMPRESSED_SWITCH_M

    def reach_m(self, max_range_m: float) -> float:
        """The reach [m]: the sensor's farthest predicted-visible range plus the margin."""
        return max_range_m + self.reach_margin_m

    def active_radius_m(self, max_range_m: float) -> float:
        """The active area's radius [m]: the reach plus the switch distance, so that a
        landmark within reach of the robot is inside the area until the next switch."""
        return self.reach_m(max_range_m) + self.switch_distance_m


@dataclass(frozen=True)
class SmootherConfig:
    """The ``smoother.*`` parameters of ``estimator: smoother`` (:mod:`agv_slam.smoother`)."""

    lag_s: float = param(
        5.0, "estimator smoother: robot poses younger than this stay in the factor graph "
        "(their pairings can be taken back and re-associated); older ones are marginalized "
        "(landmarks are kept) [s]", min=0.05, max=600.0, read_only=True)

    def __post_init__(self) -> None:
        validate_fields(self)


@dataclass(frozen=True)
class TimingConfig:
    """The ``timing.*`` parameters (the policy: ``agv_slam.slam_pipeline``)."""

    detection_latency_s: float = param(
        0.1, "Detections stamped up to this long before the newest joint state are still "
        "applied at their own stamp (older ones are dropped as late); joint states older than "
        "this behind the newest are committed [s]", min=0.0, max=10.0, read_only=True)
    transform_tolerance_s: float = param(
        0.1, "map -> odom is stamped this long after its estimate (future-dated, as "
        "slam_toolbox's transform_timeout) so that lookups up to that much after the "
        "newest joint state succeed [s]", min=0.0, max=10.0)
    # --- not parameters (docs/design.md, "Timing") ------------------------------------------
    #: a longer joint-state gap is predicted in steps of at most this [s]
    max_predict_step_s: float = MAX_PREDICT_STEP_S
    #: a wheel increment faster than this is an encoder reset or jump: resync [rad/s]
    max_plausible_wheel_speed_rad_s: float = 2.0 * MAX_WHEEL_SPEED_RAD_S
    #: a joint state older than the newest by more than this resets the filter (a bag
    #: loop); a smaller step back is dropped as late [s]
    time_jump_reset_s: float = TIME_JUMP_RESET_S

    def __post_init__(self) -> None:
        validate_fields(self)


@dataclass(frozen=True)
class ConsistencyConfig:
    """The ``consistency.*`` parameters: when ``/slam/status`` says lost (``agv_slam.consistency``)."""

    lost_covariance_trace_m2: float = param(
        1.0, "Robot position covariance trace above which the filter is lost (status ERROR) "
        "[m^2]", min=0.0)
    look_interval_s: float = param(
        0.2, "Detection sets closer together than this count as a fraction of one look in the "
        "lost test (the log-odds that the estimate is on its map, from the detection profile): "
        "the gap between two looks at which a landmark missed in the first is detected in the "
        "second as often as any, measured by make detection-profile [s]", min=0.0, max=1e4)
    # --- not parameters (docs/design.md, "Consistency") -------------------------------------
    #: landmark updates in the windowed NIS test, and the updates it needs to be judged
    nis_window: int = NIS_WINDOW
    nis_min_updates: int = NIS_MIN_UPDATES
    #: quantile of chi^2(2 n) above which the window's NIS sum means inconsistent (ERROR)
    nis_probability: float = NIS_PROBABILITY
    #: share of the window's detections dropped as late above which the status warns
    late_share_warn: float = LATE_SHARE_WARN
    #: scans a landmark must have been matched in to count as established (landmarks mapped
    #: since a kidnap are not)
    match_established_min: int = MATCH_ESTABLISHED_MIN
    #: no new landmarks enter the map while the status is ERROR
    freeze_map_on_error: bool = True

    def __post_init__(self) -> None:
        validate_fields(self)


@dataclass(frozen=True)
class OutputsConfig:
    """The ``outputs.*`` parameters: what ``ekf_slam`` publishes besides ``/slam/odom``."""

    publish_rate_hz: float = param(2.0, "Rate of /slam/path and /slam/markers [Hz]",
                                   min=0.1, max=100.0, read_only=True)
    publish_tf: bool = param(
        True, "Publish map -> odom (the SLAM correction) and odom -> base_link (dead "
        "reckoning) on /tf at every joint state; turn the base controller's odom TF off",
        read_only=True)
    publish_laser_tf: bool = param(
        True, "Publish base_link -> laser_frame on /tf_static from laser_mount_* (false when "
        "robot_state_publisher publishes it from a URDF)", read_only=True)
    # --- not parameters (docs/design.md, "I/O") ---------------------------------------------
    #: poses kept in /slam/path, and the distance between two of them [m]
    path_max_length: int = PATH_MAX_LENGTH
    path_min_spacing_m: float = PATH_MIN_SPACING_M
    #: landmark ellipses in /slam/markers [sigma]
    marker_n_sigma: float = 2.0

    def __post_init__(self) -> None:
        validate_fields(self)


@dataclass(frozen=True)
class SlamConfig:
    """Everything ``ekf_slam`` can be told, by section."""

    robot: RobotDescription = field(default_factory=RobotDescription)
    diagnostics: DiagnosticsConfig = field(default_factory=DiagnosticsConfig)
    estimator: str = param(
        "ekf", "'ekf': the paper's EKF-SLAM (every landmark updated at every scan); "
        "'compressed_ekf': the compressed EKF (exact, Guivant & Nebot): every step on the "
        "robot and the landmarks within the sensor's range + 4.5 m, the rest of the map "
        "brought up to date when the robot leaves that area; association over the active "
        "area only; 'smoother': a GTSAM fixed-lag smoother (iSAM2) whose pairings are re-checked "
        "over smoother.lag_s and taken back when the smoothed estimate rejects them (no "
        "calibrate_odometry)", choices=("ekf", "compressed_ekf", "smoother"), read_only=True)
    mode: str = param(
        "mapping", "'mapping': landmarks and robot estimated (EKF-SLAM, from map.file if set); "
        "'localization': map.file fixed, only the robot estimated (no new landmarks)",
        choices=("mapping", "localization"), read_only=True)
    initial_x_m: float = param(0.0, "Initial x in map [m]", min=-1e6, max=1e6, read_only=True)
    initial_y_m: float = param(0.0, "Initial y in map [m]", min=-1e6, max=1e6, read_only=True)
    initial_yaw_rad: float = param(0.0, "Initial yaw in map [rad]", min=-math.pi, max=math.pi,
                                   read_only=True)
    initial_sigma_xy_m: float = param(
        1e-3, "Initial position standard deviation [m]. Localization: a start this well "
        "known is tracked from at once; a wider one (beyond what the map's landmark spacing "
        "lets the association resolve, docs/maps.md) is the prior of a global relocalization "
        "from the first scans (1e3: anywhere)", min=0.0, max=1e6, read_only=True)
    initial_sigma_yaw_rad: float = param(
        1e-3, "Initial yaw standard deviation [rad] (as initial_sigma_xy_m; pi: any heading; "
        "a point-symmetric rod layout needs a prior on it)", min=0.0, max=math.pi,
        read_only=True)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    association: AssociationConfig = field(default_factory=AssociationConfig)
    landmarks: LandmarksConfig = field(default_factory=LandmarksConfig)
    map: MapConfig = field(default_factory=MapConfig)
    compressed: CompressedConfig = field(default_factory=CompressedConfig)
    smoother: SmootherConfig = field(default_factory=SmootherConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    consistency: ConsistencyConfig = field(default_factory=ConsistencyConfig)
    outputs: OutputsConfig = field(default_factory=OutputsConfig)
    #: not parameters: the covariance update's form and the update's batching (the tests'
    #: references; docs/design.md, "The Gaussian update")
    joseph_update: bool = False
    batch_update: bool = True

    def initial_pose(self) -> tuple[float, float, float]:
        """The ``initial_*`` pose (X [m], Y [m], θ [rad])."""
        return (self.initial_x_m, self.initial_y_m, self.initial_yaw_rad)

    def initial_covariance(self) -> npt.NDArray[np.float64]:
        """The 3×3 diagonal covariance of the ``initial_sigma_*`` parameters."""
        return np.diag([self.initial_sigma_xy_m ** 2, self.initial_sigma_xy_m ** 2,
                        self.initial_sigma_yaw_rad ** 2])

    def __post_init__(self) -> None:
        validate_fields(self)
        if self.mode == "localization" and not self.map.file:
            raise ConfigError("map.file", "localization mode needs a map file")
        if self.estimator == "smoother" and self.noise.calibrate_odometry:
            raise ConfigError("noise.calibrate_odometry", "estimator smoother has no odometry "
                              "calibration states: use estimator ekf or compressed_ekf with it")
