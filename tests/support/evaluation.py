"""Ground-truth laps and SLAM accuracy metrics, for the tests and the benchmarks.

Design notes: ``docs/design.md`` (tests/support/evaluation.py).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from agv_msgs_py.config import sub_configs
from agv_msgs_py.diff_drive import integrate_pose
from agv_msgs_py.geometry import wrap_angle, wrap_angles
from agv_msgs_py.robot_description import RobotDescription
from agv_slam.landmark_evidence import LandmarksConfig
from agv_slam.motion_model import wheel_increment_variance
from agv_slam.slam_config import SlamConfig
from agv_slam.slam_pipeline import SlamPipeline

FloatArray = npt.NDArray[np.float64]

LAP_START = (0.0, -3.0, 0.0)

#: Overrides with these names go to the robot description (robot.*).
ROBOT_FIELDS = frozenset(f.name for f in dataclasses.fields(RobotDescription))


@dataclass
class LapData:
    """Time-stamped wheel angles and detections with ground truth."""

    wheel_stamps_ns: npt.NDArray[np.int64]  # (K,)
    left: FloatArray  # (K,) measured cumulative wheel angles [rad]
    right: FloatArray
    left_rate: FloatArray  # (K,) [rad/s] (NaN if unknown)
    right_rate: FloatArray
    true_poses: FloatArray  # (K, 3) at the wheel stamps
    det_stamps_ns: npt.NDArray[np.int64]  # (M,)
    detections: list[FloatArray]  # M arrays (k, 2) of laser-frame points [m]
    rods: FloatArray  # (R, 2) true rod positions
    scans: list[npt.NDArray[np.float32]] = field(default_factory=list)  # simulated_lap only

    @property
    def duration_s(self) -> float:
        return 1e-9 * float(self.wheel_stamps_ns[-1] - self.wheel_stamps_ns[0])


def demo_trajectory(cruise_speed_m_s: float = 0.5):  # type: ignore[no-untyped-def]
    """The demo loop of the default world (``agv_control.trajectories``)."""
    from agv_control.trajectories import make_trajectory

    return make_trajectory("rounded_rectangle", length_m=12.0, width_m=6.0,
                           corner_radius_m=1.5, cruise_speed_m_s=cruise_speed_m_s)


def default_rods() -> FloatArray:
    """Rod centres of the default world."""
    from agv_hw_sim.world import default_world

    return default_world().rod_positions


#: Evidence presets of the SLAM tests (agv_slam.landmark_evidence, the shipped profile
#: otherwise): a candidate mapped at its first sighting; every look a full one (scans as
#: independent looks: a candidate mapped at its third sighting); and no evidence either way
#: (Pf = Pd: mapped at the first sighting, never retired).
FIRST_SIGHTING = LandmarksConfig(confirm_log_odds=0.0)
#: A flat profile for hand-derived sequences: Pd 0.99, Pf 0.01 in every bin (a match adds
#: log 99 = 4.595, a miss −4.595: a candidate is confirmed at its second look after the one
#: that created it, a landmark at the bound retired after 4 full misses).
FLAT_PROFILE = LandmarksConfig(detection_probability=(0.99,) * 4, false_probability=(0.01,) * 4)
#: ... every scan a full look.
FULL_LOOKS = LandmarksConfig(look_interval_s=0.0, detection_probability=(0.99,) * 4,
                            false_probability=(0.01,) * 4)
NO_EVIDENCE = LandmarksConfig(confirm_log_odds=0.0,
                             false_probability=LandmarksConfig().detection_probability)
#: ... and no evidence with the shipped threshold: no candidate is ever mapped.
NEVER_MAPPED = LandmarksConfig(false_probability=LandmarksConfig().detection_probability)


def slam_config(values: dict[str, object] | None = None, *, base: SlamConfig | None = None,
                **overrides: object) -> SlamConfig:
    """``base`` (default: the shipped defaults) with fields replaced by name: ``section__field`` (or
    ``"section.field"`` in ``values``) for a section's field, a robot description field by
    its own name, anything else at the top. Unlike a parameter file, the code may set the
    constants too (``joseph_update``, ``landmarks__confirm_log_odds``)."""
    flat: dict[str, object] = {**(values or {}),
                               **{k.replace("__", "."): v for k, v in overrides.items()}}
    subs = sub_configs(SlamConfig)
    start = base if base is not None else SlamConfig()
    top: dict[str, object] = {}
    nested: dict[str, dict[str, object]] = {}
    for key, value in flat.items():
        head, dot, tail = key.partition(".")
        if dot:
            nested.setdefault(head, {})[tail] = value
        elif key in ROBOT_FIELDS:
            nested.setdefault("robot", {})[key] = value
        else:
            top[key] = value
    for head, fields_ in nested.items():
        section = top.get(head, getattr(start, head) if head in subs else None)
        if section is None:
            raise KeyError(f"{head}: not a section of SlamConfig")
        top[head] = dataclasses.replace(section, **fields_)  # type: ignore[call-overload]
    return dataclasses.replace(start, **top)  # type: ignore[arg-type]


def lap_config(values: dict[str, object] | None = None, **overrides: object) -> SlamConfig:
    """:func:`slam_config` anchored at the lap's start pose (map frame = world frame)."""
    base: dict[str, object] = {"initial_x_m": LAP_START[0], "initial_y_m": LAP_START[1],
                               "initial_yaw_rad": LAP_START[2]}
    return slam_config({**base, **(values or {})}, **overrides)


def synthetic_lap(cfg: SlamConfig, rng: np.random.Generator, *, wheel_rate_hz: float = 50.0,
                  obs_rate_hz: float = 10.0, max_range_m: float = 8.0,
                  fov_rad: float = math.pi, duration_s: float | None = None,
                  sample_initial_pose: bool = True,
                  true_scales: tuple[float, float, float] = (1.0, 1.0, 1.0),
                  laps: int = 1, slip: bool = False,
                  kidnap: tuple[float, float, float, float] | None = None) -> LapData:
    """Kinematic lap with noise drawn from exactly the filter's models (see module doc).

    ``true_scales`` (k_L, k_R, k_s): the body's left and right wheel radii and separation
    over the nominal ``cfg.robot`` ones; the wheel angles are those of the true body.
    ``laps`` repeats the loop (``duration_s`` counts from the start of the first).
    ``slip``: the wheel noise moves the body and the encoders count exactly (a real robot's
    slip); else the body follows the trajectory and the encoders count with that noise.
    """
    traj = demo_trajectory()
    t_end = laps * traj.duration_s if duration_s is None else duration_s
    ts = np.arange(0.0, t_end + 1e-9, 1.0 / wheel_rate_hz)
    lap_index, t_lap = np.divmod(ts, traj.duration_s)
    s_arc = traj.profile.evaluate(t_lap)[0] + lap_index * traj.length_m
    theta = np.unwrap(traj.sample_many(t_lap)[:, 2])
    r, hs = cfg.robot.wheel_radius_m, cfg.robot.half_separation_m
    kl, kr, ks = true_scales
    d_s, d_th = np.diff(s_arc), np.diff(theta)
    roll_r, roll_l = d_s + ks * hs * d_th, d_s - ks * hs * d_th  # rolled distances [m]
    true_dr = roll_r / (kr * r)
    true_dl = roll_l / (kl * r)
    var_r = np.array([wheel_increment_variance(d, cfg.noise.wheel_var_per_rad,
                                               cfg.noise.wheel_floor_rad) for d in true_dr])
    var_l = np.array([wheel_increment_variance(d, cfg.noise.wheel_var_per_rad,
                                               cfg.noise.wheel_floor_rad) for d in true_dl])
    noise_r = rng.normal(0.0, 1.0, true_dr.size) * np.sqrt(var_r)
    noise_l = rng.normal(0.0, 1.0, true_dl.size) * np.sqrt(var_l)
    if slip:
        meas_dr, meas_dl = true_dr, true_dl
        roll_r = roll_r + noise_r * (kr * r)
        roll_l = roll_l + noise_l * (kl * r)
    else:
        meas_dr, meas_dl = true_dr + noise_r, true_dl + noise_l
    p0 = np.array([cfg.initial_x_m, cfg.initial_y_m, cfg.initial_yaw_rad])
    if sample_initial_pose:
        sig = np.array([cfg.initial_sigma_xy_m, cfg.initial_sigma_xy_m, cfg.initial_sigma_yaw_rad])
        p0 = p0 + rng.normal(0.0, 1.0, 3) * sig
    poses = np.empty((ts.size, 3))
    poses[0] = p0
    for k in range(1, ts.size):
        poses[k] = integrate_pose(poses[k - 1], roll_r[k - 1], roll_l[k - 1], 1.0, ks * hs,
                                  "exact")
        if kidnap is not None and ts[k - 1] < kidnap[0] <= ts[k]:
            poses[k] += kidnap[1:]
            poses[k, 2] = wrap_angle(poses[k, 2])
    stamps = np.round(ts * 1e9).astype(np.int64)
    rods = default_rods()
    det_every = max(1, round(wheel_rate_hz / obs_rate_hz))
    det_stamps, dets = [], []
    mx, my, myaw = cfg.robot.laser_mount_pose
    for k in range(det_every, ts.size, det_every):
        # Observe halfway between two wheel states: exercises the interpolation.
        k0 = k - 1
        f = 0.5
        pose = _interp_pose(poses[k0], poses[k], f)
        x, y, th = pose
        sx = x + math.cos(th) * mx - math.sin(th) * my
        sy = y + math.sin(th) * mx + math.cos(th) * my
        d = rods - (sx, sy)
        rng_true = np.hypot(d[:, 0], d[:, 1])
        brg_true = wrap_angles(np.arctan2(d[:, 1], d[:, 0]) - th - myaw)
        vis = (rng_true <= max_range_m) & (np.abs(brg_true) <= 0.5 * fov_rad)
        zr = rng_true[vis] + rng.normal(0.0, cfg.noise.range_sigma_m, int(vis.sum()))
        zb = brg_true[vis] + rng.normal(0.0, cfg.noise.bearing_sigma_rad, int(vis.sum()))
        dets.append(np.column_stack([zr * np.cos(zb), zr * np.sin(zb)]))
        det_stamps.append(int(stamps[k0] + round(f * (stamps[k] - stamps[k0]))))
    left = np.concatenate([[0.0], np.cumsum(meas_dl)])
    right = np.concatenate([[0.0], np.cumsum(meas_dr)])
    nan = np.full(ts.size, np.nan)
    return LapData(stamps, left, right, nan, nan.copy(), poses,
                   np.array(det_stamps, dtype=np.int64), dets, rods)


def _interp_pose(a: FloatArray, b: FloatArray, f: float) -> FloatArray:
    d = b - a
    d[2] = wrap_angle(d[2])
    return a + f * d


def simulated_lap(seed: int = 0, *, keep_scans: bool = False,
                  detector_method: str = "cluster", duration_s: float | None = None,
                  sim_config: object | None = None, laps: int = 1) -> LapData:
    """``laps`` laps (or their first ``duration_s``) of the ``agv_hw_sim`` core + detector
    core, driven open loop by the demo loop's (V, ω); ``sim_config`` (a ``SimConfig``,
    its seed replaced by ``seed``) gives the body, e.g. a true geometry and slip."""
    from agv_hw_sim.sim_core import AgvSimulator, SimConfig
    from agv_hw_sim.world import default_world
    from agv_slam.detector import detect_landmarks
    from agv_slam.detector_base import DetectorConfig

    world = default_world()
    sim_cfg = (SimConfig(seed=seed) if sim_config is None
               else dataclasses.replace(sim_config, seed=seed))  # type: ignore[type-var]
    sim = AgvSimulator(sim_cfg, world)
    det_cfg = DetectorConfig(method=detector_method)
    traj = demo_trajectory()
    phys_ns = round(1e9 / sim_cfg.physics_rate_hz)
    js_every = round(sim_cfg.physics_rate_hz / sim_cfg.joint_states_rate_hz)
    scan_every = round(sim_cfg.physics_rate_hz / sim_cfg.laser.rate_hz)
    lap_s = traj.duration_s + 1.0
    total_s = laps * lap_s if duration_s is None else duration_s
    n_steps = math.ceil(total_s * sim_cfg.physics_rate_hz)
    from agv_hw_sim.lidar import beam_angles

    angles = beam_angles(sim_cfg.laser)
    stamps, left, right, lr, rr, poses = [], [], [], [], [], []
    det_stamps, dets, scans = [], [], []

    def record() -> None:
        enc = sim.encoder_angles()
        rates = sim.wheel_rates
        stamps.append(sim.time_ns)
        left.append(enc[0])
        right.append(enc[1])
        lr.append(rates[0])
        rr.append(rates[1])
        poses.append(sim.pose)

    record()
    ref = traj.sample_many(np.remainder(np.arange(n_steps) * phys_ns * 1e-9, lap_s))
    for k in range(n_steps):
        sim.step(phys_ns * 1e-9, float(ref[k, 3]), float(ref[k, 4]))
        if (k + 1) % js_every == 0:
            record()
        if (k + 1) % scan_every == 0:
            ranges = sim.scan().astype(np.float32)  # as a LaserScan carries them
            # LaserScan carries float32 angles: detect with the values a message would hold.
            pts = detect_landmarks(ranges, float(np.float32(angles[0])),
                                   float(np.float32(sim_cfg.laser.resolution_rad)), det_cfg,
                                   scan_range_min=sim_cfg.laser.min_range_m,
                                   scan_range_max=sim_cfg.laser.max_range_m)
            det_stamps.append(sim.time_ns)
            dets.append(np.asarray(pts, dtype=float).reshape(-1, 2))
            if keep_scans:
                scans.append(ranges)
    return LapData(np.array(stamps, dtype=np.int64), np.array(left), np.array(right),
                   np.array(lr), np.array(rr), np.array(poses),
                   np.array(det_stamps, dtype=np.int64), dets, world.rod_positions, scans)


@dataclass
class RunResult:
    """Estimates of one pipeline run over a lap (aligned with the lap's wheel stamps)."""

    poses: FloatArray  # (K, 3)
    covariances: FloatArray  # (K, 3, 3)
    landmarks: FloatArray  # (n, 2)
    landmark_covariances: FloatArray  # (n, 2, 2)
    pipeline: SlamPipeline


def run_pipeline(lap: LapData, cfg: SlamConfig) -> RunResult:
    """Feed a lap to a fresh :class:`SlamPipeline` in stamp order (detections first on ties)."""
    pipe = SlamPipeline(cfg)
    poses = np.full((lap.wheel_stamps_ns.size, 3), np.nan)
    covs = np.full((lap.wheel_stamps_ns.size, 3, 3), np.nan)
    j = 0
    n_det = lap.det_stamps_ns.size
    for k, t in enumerate(lap.wheel_stamps_ns):
        while j < n_det and lap.det_stamps_ns[j] <= t:
            pipe.on_landmarks(int(lap.det_stamps_ns[j]), lap.detections[j])
            j += 1
        est = pipe.on_wheel_state(int(t), float(lap.left[k]), float(lap.right[k]),
                                  float(lap.left_rate[k]), float(lap.right_rate[k]))
        if est is not None:
            poses[k] = est.pose
            covs[k] = est.covariance
    lms, lcov = pipe.landmark_map()
    return RunResult(poses, covs, lms, lcov, pipe)


def pose_errors(est: FloatArray, truth: FloatArray) -> FloatArray:
    """(K, 3) errors (x, y, yaw wrapped)."""
    e = np.asarray(est, dtype=float) - np.asarray(truth, dtype=float)
    e[:, 2] = wrap_angles(e[:, 2])
    return e


def position_rmse(est: FloatArray, truth: FloatArray) -> float:
    """RMS of the position error [m]."""
    e = pose_errors(est, truth)
    return float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)))


def pose_nees(est: FloatArray, cov: FloatArray, truth: FloatArray) -> FloatArray:
    """(K,) normalized estimation error squared of the 3-dof pose."""
    e = pose_errors(est, truth)
    return np.einsum("ki,ki->k", e, np.linalg.solve(cov, e[..., None])[..., 0])


def match_landmarks(est: FloatArray, rods: FloatArray, radius_m: float = 0.5
                    ) -> tuple[FloatArray, npt.NDArray[np.intp]]:
    """Distance from each estimated landmark to its nearest rod, and that rod's index."""
    if est.shape[0] == 0:
        return np.zeros(0), np.zeros(0, dtype=np.intp)
    d = np.hypot(est[:, None, 0] - rods[None, :, 0], est[:, None, 1] - rods[None, :, 1])
    idx = np.argmin(d, axis=1)
    return d[np.arange(est.shape[0]), idx], idx


