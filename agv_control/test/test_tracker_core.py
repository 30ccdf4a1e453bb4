"""TrackerCore: configuration checks, the safety state machine, closed loops with a unicycle."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from agv_control import tracker_core
from agv_control.tracker_core import (
    PoseSample,
    Status,
    TrackerConfig,
    TrackerCore,
    TrackerOutput,
    build_trajectory,
)
from agv_control.trajectories import DEFAULT_KIND, TRAJECTORY_DEFAULTS, make_trajectory
from agv_msgs_py.config import (
    ConfigError,
    config_from_mapping,
    load_ros_parameters,
    parameter_fields,
)
from agv_msgs_py.diff_drive import max_wheel_speed, unicycle_arc

YAML = Path(__file__).resolve().parents[1] / "config" / "backstepping_tracker.yaml"
ZERO_COV = np.zeros((3, 3))
DT = 0.02  # 50 Hz


def sample(t: float, pose: np.ndarray, v: float = 0.0, w: float = 0.0,
           cov: np.ndarray = ZERO_COV) -> PoseSample:
    return PoseSample(t, np.asarray(pose, dtype=float), cov, v, w)


def run_closed_loop(core: TrackerCore, pose: np.ndarray, t_end: float, latency_ticks: int = 0,
                    t0: float = 0.0, twist: tuple[float, float] = (0.0, 0.0)
                    ) -> tuple[list[TrackerOutput], np.ndarray, np.ndarray]:
    """Drive a unicycle with the core at 50 Hz from time ``t0`` to ``t0 + t_end``, starting at
    ``pose`` with ``twist`` (V, ω); the pose reaches the core ``latency_ticks`` late.

    Returns the outputs, the true poses at each tick and the true position error w.r.t.
    the reference published at that tick.
    """
    history = [(t0, pose.copy(), *twist)]  # (stamp, pose, v, w) measured at stamp
    outs, poses, errs = [], [], []
    t = t0
    t_end = t0 + t_end
    while t < t_end:
        stamp, p_meas, v_meas, w_meas = history[max(0, len(history) - 1 - latency_ticks)]
        core.on_pose(sample(stamp, p_meas, v_meas, w_meas))
        out = core.step(t)
        assert out is not None
        outs.append(out)
        poses.append(pose.copy())
        errs.append(math.hypot(out.reference.x - pose[0], out.reference.y - pose[1]))
        pose = unicycle_arc(pose, out.v, out.w, DT)
        t = round(t + DT, 9)
        history.append((t, pose.copy(), out.v, out.w))
    return outs, np.array(poses), np.array(errs)


# --- configuration ---------------------------------------------------------------------------
def test_shipped_yaml_is_the_default_config() -> None:
    params = load_ros_parameters(str(YAML), "backstepping_tracker")
    assert config_from_mapping(TrackerConfig, params) == TrackerConfig()
    declared = {name for name, _, _ in parameter_fields(TrackerConfig)}
    assert declared - set(params) == {"waypoints"}  # an empty list cannot be written in rcl YAML


@pytest.mark.parametrize(("changes", "match"), [
    ({"max_wheel_speed_rad_s": 5.0}, r"'max_wheel_speed_rad_s'.*5\.83 rad/s"),
    ({"ramp_accel_m_s2": 0.5, "max_linear_accel_m_s2": 0.4}, "'max_linear_accel_m_s2'"),
    ({"k2": 0.0}, "'k2': must be > 0"),
    ({"k1": -1.0}, "'k1'.*below the minimum"),
    ({"k3": math.inf}, "'k3': must be finite"),
    ({"corner_radius_m": 3.5}, "'corner_radius_m'"),
    ({"trajectory": "spiral"}, "'trajectory'"),
    ({"trajectory": "waypoints"}, "'waypoints'.*>= 2 points"),
])
def test_contradictory_or_bad_parameters_are_refused(changes: dict[str, object],
                                                     match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        TrackerConfig(**changes)  # type: ignore[arg-type]


def test_runtime_gain_change_revalidates() -> None:
    cfg = TrackerConfig()
    assert dataclasses.replace(cfg, k1=3.0).k1 == 3.0
    with pytest.raises(ConfigError, match="'k2'"):
        dataclasses.replace(cfg, k2=-1.0)


# --- state machine ------------------------------------------------------------------------------
def ideal(**changes: object) -> TrackerConfig:
    """Config for an ideal (lag-free) unicycle plant: no feedforward lead."""
    return TrackerConfig(**{"feedforward_lead_s": 0.0, **changes})  # type: ignore[arg-type]


#: The safety checks off, for tests of other features that teleport the pose or start far off.
UNGUARDED: dict[str, object] = {"max_following_error_m": 0.0, "max_heading_error_rad": 0.0,
                                "max_pose_jump_m": 0.0, "max_pose_jump_rad": 0.0,
                                "resume_delay_s": 0.0, "max_rejoin_offset_m": 100.0,
                                "latency_budget_s": 0.0}


def line_core(**changes: object) -> TrackerCore:
    return TrackerCore(ideal(**{"trajectory": "line", "length_m": 5.0, **changes}))


def test_waits_for_a_pose_then_starts_the_trajectory() -> None:
    core = line_core()
    out = core.step(10.0)
    assert out is not None and out.status is Status.WAITING and (out.v, out.w) == (0.0, 0.0)
    assert core.step(10.0) is None  # the clock did not advance: no-op
    core.on_pose(sample(10.0, [0.0, 0.0, 0.0]))
    out = core.step(10.02)
    assert out is not None and out.status is Status.TRACKING and out.trajectory_time_s == 0.0
    out = core.step(10.04)
    assert out is not None and out.trajectory_time_s == pytest.approx(0.02)
    assert out.v > 0.0


def test_start_delay() -> None:
    core = line_core(start_delay_s=1.0)
    core.on_pose(sample(0.0, [0.0, 0.0, 0.0]))
    for t in (0.0, 0.5, 0.98):
        core.on_pose(sample(t, [0.0, 0.0, 0.0]))
        out = core.step(t)
        assert out is not None and out.status is Status.START_DELAY and out.v == 0.0
    core.on_pose(sample(1.02, [0.0, 0.0, 0.0]))
    out = core.step(1.02)
    assert out is not None and out.status is Status.TRACKING
    assert out.trajectory_time_s == pytest.approx(0.02)


def test_stale_pose_stops_at_once_pauses_and_resumes_without_jump() -> None:
    core = line_core()
    t = 0.0
    for _ in range(200):  # 4 s of fresh poses exactly on the reference (cruising by then)
        out = core.step(t)
        assert out is not None
        ref = out.reference
        core.on_pose(sample(t, ref.pose, ref.v, ref.w))
        t = round(t + DT, 9)
    last_pose_t = round(t - DT, 9)
    outs = []
    for _ in range(30):  # no more poses
        out = core.step(t)
        assert out is not None
        outs.append((t, out))
        t = round(t + DT, 9)
    stale = [(ts, o) for ts, o in outs if o.status is not Status.TRACKING]
    tracking = [o for _, o in outs if o.status is Status.TRACKING]
    assert stale and tracking and tracking[-1].v > 0.0
    assert all(o.status is Status.STALE and (o.v, o.w) == (0.0, 0.0) for _, o in stale)
    first_zero_t = stale[0][0]
    assert first_zero_t - last_pose_t <= core.config.pose_timeout_s + DT + 1e-9
    paused = tracking[-1].trajectory_time_s
    assert all(o.trajectory_time_s == paused for _, o in stale)  # time paused
    # fresh pose again: trajectory time continues from where it paused and the reference
    # restarts from rest, accelerating like the trajectory's own ramps (λ: 0 → 1)
    cfg = core.config
    v_cruise = core.trajectory.sample(paused).v
    ramp_s = math.pi * v_cruise / (2 * cfg.ramp_accel_m_s2)
    pose = core.trajectory.sample(paused).pose
    # first the pose must be trustworthy for resume_delay_s with the AGV at rest: held at zero
    t_fresh = t
    while t - t_fresh < cfg.resume_delay_s - 1e-9:
        core.on_pose(sample(t, pose, 0.0, 0.0))
        out = core.step(t)
        assert out is not None and out.status is Status.HOLD and (out.v, out.w) == (0.0, 0.0)
        assert out.trajectory_time_s == paused
        t = round(t + DT, 9)
    ref_v, taus = [], [paused]
    for _ in range(int(ramp_s / DT) + 10):
        core.on_pose(sample(t, pose, 0.0, 0.0))
        out = core.step(t)
        assert out is not None and out.status is Status.TRACKING
        ref_v.append(out.reference.v)
        taus.append(out.trajectory_time_s)
        pose = out.reference.pose  # the AGV follows perfectly
        t = round(t + DT, 9)
    assert ref_v[0] < 0.01 * v_cruise
    assert ref_v[-1] == pytest.approx(core.trajectory.sample(taus[-1]).v)  # λ back to 1
    assert np.max(np.diff(ref_v)) <= cfg.ramp_accel_m_s2 * DT * 1.001
    assert np.all(np.diff(taus) > 0) and taus[1] - paused < 0.01 * DT


def test_resume_resynchronizes_to_an_agv_that_coasted_ahead() -> None:
    """While the pose was stale the AGV coasted on: it resumes there, never backwards."""
    core = line_core()
    t = 0.0
    for _ in range(200):  # cruising on the reference
        out = core.step(t)
        assert out is not None
        core.on_pose(sample(t, out.reference.pose, out.reference.v, out.reference.w))
        t = round(t + DT, 9)
    while (out := core.step(t)) is not None and out.status is Status.TRACKING:
        t = round(t + DT, 9)
    assert out is not None and out.status is Status.STALE
    ref_paused = core.trajectory.sample(core._tau)  # noqa: SLF001 - the paused reference
    # the AGV is 0.3 m further along the line than the paused reference, at rest
    ahead = ref_paused.pose + np.array([0.3 * math.cos(ref_paused.theta),
                                        0.3 * math.sin(ref_paused.theta), 0.0])
    t = round(t + DT, 9)
    t_fresh = t
    while True:  # held until the pose has been trustworthy for resume_delay_s
        core.on_pose(sample(t, ahead, 0.0, 0.0))
        out = core.step(t)
        assert out is not None
        if out.status is not Status.HOLD:
            break
        t = round(t + DT, 9)
    assert t - t_fresh == pytest.approx(core.config.resume_delay_s, abs=DT)
    assert out.status is Status.TRACKING
    assert abs(out.error[0]) < 0.01 and abs(out.error[1]) < 1e-6  # e1 ≈ 0: no backing up
    assert out.v >= 0.0
    assert core.trajectory.sample(core._tau).x == pytest.approx(ahead[0], abs=0.01)  # noqa: SLF001


def test_non_finite_and_lost_poses_stop_immediately() -> None:
    core = line_core(max_pose_covariance_trace=0.5, **UNGUARDED)
    core.on_pose(sample(0.0, [0.0, 0.0, 0.0]))
    assert core.step(0.0).status is Status.TRACKING  # type: ignore[union-attr]
    assert core.on_pose(sample(0.02, [math.nan, 0.0, 0.0])) is Status.INVALID
    out = core.step(0.02)
    assert out is not None and out.status is Status.INVALID and (out.v, out.w) == (0.0, 0.0)
    assert core.on_pose(sample(0.04, [0.0, 0.0, 0.0], v=math.inf)) is Status.INVALID
    assert core.on_pose(sample(0.04, [0.0, 0.0, 0.0], cov=np.diag([0.3, 0.3, 0.01]))) is Status.LOST
    out = core.step(0.04)
    assert out is not None and out.status is Status.LOST and out.v == 0.0
    assert core.on_pose(sample(0.06, [0.0, 0.0, 0.0], cov=np.diag([0.1, 0.1, 0.01]))) \
        is Status.TRACKING
    assert core.step(0.06).status is Status.TRACKING  # type: ignore[union-attr]


def test_latency_compensation_propagates_the_pose_with_its_twist() -> None:
    for on in (True, False):
        core = line_core(latency_compensation=on, **UNGUARDED)
        core.on_pose(sample(0.0, [0.0, 0.0, 0.0]))
        core.step(0.0)
        # pose 0.1 s old, driving +x at 0.5 m/s: now it is 5 cm further
        core.on_pose(sample(0.9, [0.2, 0.0, 0.0], v=0.5, w=0.0))
        out = core.step(1.0)
        assert out is not None and out.error is not None
        expected_x = 0.25 if on else 0.2
        assert out.error[0] == pytest.approx(out.reference.x - expected_x, abs=1e-12)
        # a pose stamped 0.1 s after the command time (sim: /clock arrived late) goes back
        core.on_pose(sample(1.12, [0.2, 0.0, 0.0], v=0.5, w=0.0))
        out = core.step(1.02)
        assert out is not None and out.error is not None and out.status is Status.TRACKING
        expected_x = 0.15 if on else 0.2
        assert out.error[0] == pytest.approx(out.reference.x - expected_x, abs=1e-12)


def test_a_pose_stamped_ahead_of_the_clock_times_out_from_its_arrival() -> None:
    """A node clock that lags its poses (sim time, loaded machine) must not stop the AGV, and a
    pose stamped far ahead must not keep it driving after the source died."""
    core = line_core(pose_timeout_s=0.25)
    core.on_pose(PoseSample(0.0, np.zeros(3), ZERO_COV, 0.0, 0.0, received_s=0.0))
    core.step(0.0)
    core.on_pose(PoseSample(10.0, np.zeros(3), ZERO_COV, 0.0, 0.0, received_s=0.02))
    out = core.step(0.02)
    assert out is not None and out.status is Status.TRACKING  # fresh: it just arrived
    out = core.step(0.26)
    assert out is not None and out.status is Status.TRACKING
    out = core.step(0.28)  # 0.26 s after it arrived, 9.7 s before its stamp
    assert out is not None and out.status is Status.STALE and (out.v, out.w) == (0.0, 0.0)


def test_brakes_within_the_acceleration_limit_at_the_end_and_holds_zero() -> None:
    core = line_core(length_m=1.0)
    duration = core.trajectory.duration_s
    t, outs = 0.0, []
    while t < duration + 1.5:
        # the AGV "is" 0.3 m behind the reference: the command stays well above zero
        ref = core.trajectory.sample(outs[-1].trajectory_time_s if outs else 0.0)
        core.on_pose(sample(t, ref.pose - np.array([0.3, 0.0, 0.0])))
        out = core.step(t)
        assert out is not None
        outs.append(out)
        t = round(t + DT, 9)
    fin = [o for o in outs if o.status is Status.FINISHED]
    assert fin, "trajectory never finished"
    i0 = outs.index(fin[0])
    v = np.array([o.v for o in outs[i0 - 1:]])
    assert v[0] == pytest.approx(0.3 * core.config.k1, rel=0.05)  # moving when the end came
    assert np.all(np.diff(v) <= 1e-12)
    assert np.max(np.abs(np.diff(v))) <= core.config.max_linear_accel_m_s2 * DT + 1e-12
    assert v[-1] == 0.0 and all(o.w == 0.0 for o in outs[-10:])


# --- closed loops ---------------------------------------------------------------------------------
def test_default_loop_with_perfect_pose_tracks_to_the_millimetre() -> None:
    """The only transients are at the line/arc joints, where ω_r steps by V/r_c = 0.33 rad/s
    and the angular acceleration limit spreads the step (about 1 mm there)."""
    core = TrackerCore(ideal())
    outs, poses, errs = run_closed_loop(core, core.trajectory.start_pose(),
                                        core.trajectory.duration_s + 1.0)
    assert outs[-1].status is Status.FINISHED and outs[-1].v == 0.0
    assert np.max(errs) < 1.5e-3
    assert np.sqrt(np.mean(errs**2)) < 0.5e-3
    assert math.hypot(*(poses[-1][:2] - core.trajectory.start_pose()[:2])) < 1e-3


def test_initial_offset_converges_through_the_core() -> None:
    core = TrackerCore(ideal(trajectory="figure_eight", length_m=10.0, width_m=5.0))
    start = core.trajectory.start_pose() + np.array([0.4, -0.3, 0.8])
    outs, _, errs = run_closed_loop(core, start, 40.0)
    times = np.array([o.trajectory_time_s for o in outs])
    assert errs[0] > 0.4
    assert np.max(errs[times > 20.0]) < 1e-3
    peak = max(max_wheel_speed(o.v, o.w, 0.1, 0.25) for o in outs)
    assert peak <= core.config.max_wheel_speed_rad_s + 1e-9
    dv = np.abs(np.diff([o.v for o in outs]))
    assert np.max(dv) <= core.config.max_linear_accel_m_s2 * DT + 1e-12


def test_latency_compensation_helps_with_a_late_pose() -> None:
    """Pose one tick (20 ms) late: uncompensated the AGV lags ~V·20 ms = 1 cm; propagated with
    its own twist the error stays well below a millimetre."""
    worst = {}
    for on in (True, False):
        core = TrackerCore(ideal(trajectory="figure_eight", latency_compensation=on))
        _, _, errs = run_closed_loop(core, core.trajectory.start_pose(), 40.0, latency_ticks=1)
        worst[on] = float(np.max(errs))
    assert worst[True] < 0.2e-3
    assert worst[False] > 5e-3


def test_saturation_keeps_wheel_limits_on_a_too_demanding_trajectory() -> None:
    """1.5 m/s on a 0.5 m circle needs 22.5 rad/s per wheel: commands stay within 12 rad/s,
    the AGV still turns on the reference's curvature (scaled V and ω), only slower."""
    cfg = ideal(trajectory="circle", radius_m=0.5)
    demanding = make_trajectory("circle", radius_m=0.5, cruise_speed_m_s=1.5, ramp_accel_m_s2=0.5)
    core = TrackerCore(cfg, trajectory=demanding)
    outs, poses, _ = run_closed_loop(core, demanding.start_pose(), 8.0)
    r, s = cfg.robot.wheel_radius_m, cfg.robot.half_separation_m
    peaks = [max_wheel_speed(o.v, o.w, r, s) for o in outs]
    assert max(peaks) <= cfg.max_wheel_speed_rad_s + 1e-9
    assert max(peaks) == pytest.approx(cfg.max_wheel_speed_rad_s)  # the limit was reached
    assert min(o.saturation_scale for o in outs) < 0.65
    radius = np.hypot(poses[:, 0], poses[:, 1])
    assert np.all(np.abs(radius - 0.5) < 0.25)  # still circling about the centre


def test_feedforward_lead_compensates_a_lagging_drive() -> None:
    """Drive with a 50 ms first-order lag on (V, ω): leading the feedforward by the lag
    removes the a·τ/k1 along-track error of the ramps and the lag on the curves."""
    tau, dt_plant = 0.05, 0.005
    worst = {}
    for lead in (0.0, tau):
        core = TrackerCore(TrackerConfig(trajectory="figure_eight", length_m=6.0, width_m=3.0,
                                         feedforward_lead_s=lead))
        pose, vw, cmd = core.trajectory.start_pose(), np.zeros(2), np.zeros(2)
        errs = []
        for k in range(int(30.0 / dt_plant)):
            t = k * dt_plant
            if k % 4 == 0:  # 50 Hz controller, perfect pose
                core.on_pose(sample(t, pose, vw[0], vw[1]))
                out = core.step(t)
                assert out is not None
                cmd = np.array([out.v, out.w])
                if t > 5.0:
                    errs.append(math.hypot(out.reference.x - pose[0], out.reference.y - pose[1]))
            vw = vw + (cmd - vw) * (1.0 - math.exp(-dt_plant / tau))
            pose = unicycle_arc(pose, vw[0], vw[1], dt_plant)
        worst[lead] = max(errs)
    assert worst[tau] < 0.5e-3
    assert worst[0.0] > 3e-3


def test_build_trajectory_uses_the_config() -> None:
    tr = build_trajectory(TrackerConfig(trajectory="circle", radius_m=2.0, laps=2))
    assert tr.length_m == pytest.approx(8 * math.pi)


def test_a_gain_change_neither_rebuilds_nor_resamples_the_trajectory(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Validating a config samples the trajectory (feasibility) once per set of trajectory
    parameters; run-time changes (gains, limits) reuse it, and so does the core."""
    calls = {"build": 0, "sample": 0}
    build, sample = tracker_core.make_trajectory, tracker_core.required_wheel_speed

    def counted_build(*a: object, **kw: object) -> object:
        calls["build"] += 1
        return build(*a, **kw)  # type: ignore[arg-type]

    def counted_sample(*a: object, **kw: object) -> float:
        calls["sample"] += 1
        return sample(*a, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(tracker_core, "make_trajectory", counted_build)
    monkeypatch.setattr(tracker_core, "required_wheel_speed", counted_sample)
    cfg = TrackerConfig(trajectory="figure_eight", length_m=11.25, width_m=5.5)  # not cached
    assert calls == {"build": 1, "sample": 1}
    for k1 in (1.0, 2.5, 3.0):
        cfg = dataclasses.replace(cfg, k1=k1, max_wheel_speed_rad_s=12.0 + k1)
    core = TrackerCore(cfg)
    assert calls == {"build": 1, "sample": 1}
    assert core.trajectory is build_trajectory(cfg)
    with pytest.raises(ConfigError, match="'max_wheel_speed_rad_s'"):  # still checked
        dataclasses.replace(cfg, max_wheel_speed_rad_s=1.0)
    with pytest.raises(ConfigError, match="'max_linear_accel_m_s2'"):
        dataclasses.replace(cfg, max_linear_accel_m_s2=0.1)
    assert calls == {"build": 1, "sample": 1}


def test_one_set_of_trajectory_defaults() -> None:
    """TrackerConfig's trajectory fields default to make_trajectory's defaults, so a kind
    built from either is the same trajectory (the line is 12 m in both)."""
    fields = {f.name: f.default for f in dataclasses.fields(TrackerConfig)}
    assert fields["trajectory"] == DEFAULT_KIND
    for name, default in TRAJECTORY_DEFAULTS.items():
        assert fields[name] == default, name
    for kind in ("line", "circle", "figure_eight", "rounded_rectangle"):
        a, b = make_trajectory(kind), build_trajectory(TrackerConfig(trajectory=kind))
        assert (a.length_m, a.duration_s) == (b.length_m, b.duration_s), kind
    assert make_trajectory("line").length_m == pytest.approx(12.0)


# --- irregular command intervals (a command per pose, a watchdog) ------------------------------
def test_one_command_per_pose_and_none_at_the_same_instant() -> None:
    """A pose per stamp gives a command per pose; a second step at the same clock value
    gives none (nothing to roll back): the pose that came meanwhile serves the next one,
    which then equals the command a single step with that pose gives."""
    cfg = ideal(trajectory="figure_eight")
    a, b = TrackerCore(cfg), TrackerCore(cfg)
    ref0 = a.trajectory.start_pose()
    for core in (a, b):
        for k in range(3):
            core.on_pose(sample(0.02 * k, ref0 + [0.01 * k, 0.0, 0.0]))
            assert core.step(0.02 * k) is not None
    a.on_pose(sample(0.06, ref0 + [0.03, -0.01, 0.02]))
    first = a.step(0.06)
    assert first is not None and first.dt_s == pytest.approx(0.02)
    a.on_pose(sample(0.06, ref0 + [0.02, 0.01, -0.01]))  # same clock value
    assert a.step(0.06) is None and a.step(0.06 - 1e-3) is None
    nxt = a.step(0.08)
    b.on_pose(sample(0.06, ref0 + [0.03, -0.01, 0.02]))
    b.step(0.06)
    b.on_pose(sample(0.06, ref0 + [0.02, 0.01, -0.01]))
    direct = b.step(0.08)
    assert nxt is not None and direct is not None and nxt.dt_s == pytest.approx(0.02)
    assert (nxt.v, nxt.w, nxt.trajectory_time_s) == (direct.v, direct.w,
                                                      direct.trajectory_time_s)


def test_acceleration_limit_uses_the_actual_interval() -> None:
    """Far behind the reference, V climbs at exactly a·dt for each irregular dt."""
    core = line_core(max_linear_accel_m_s2=1.0, **UNGUARDED)
    core.on_pose(sample(0.0, [-1.0, 0.0, 0.0]))
    out = core.step(0.0)
    assert out is not None and out.v == 0.0  # first command: no interval to accelerate over
    t, v = 0.0, 0.0
    for dt in (0.005, 0.013, 0.002, 0.02, 0.0071):
        t += dt
        core.on_pose(sample(t, [-1.0, 0.0, 0.0]))
        out = core.step(t)
        assert out is not None and out.dt_s == pytest.approx(dt, abs=1e-12)
        v += 1.0 * dt
        assert out.v == pytest.approx(v, abs=1e-12)
        assert out.trajectory_time_s == pytest.approx(t, abs=1e-12)  # advances by dt


@pytest.mark.parametrize(("dt", "hold"), [
    (0.005, 0.005),  # the core learns the actual interval ...
    (0.05, 0.02),  # ... bounded by the watchdog period
])
def test_feedforward_looks_half_the_hold_ahead(dt: float, hold: float) -> None:
    """On the reference with e = 0, Eq. (6) reduces to (V_r, ω_r) of the feedforward instant
    τ + ½h: while ramping up, V = V_r(τ + ½h) tells the hold h the core assumed."""
    core = line_core(length_m=20.0)
    t = 0.0
    for _ in range(round(0.5 / dt)):  # the running mean settles; mid-ramp after 0.5 s
        out = core.step(t)
        assert out is not None
        core.on_pose(sample(t + dt, core.trajectory.sample(out.trajectory_time_s + dt).pose))
        t = round(t + dt, 9)
    out = core.step(t)
    assert out is not None and out.error is not None
    assert np.max(np.abs(out.error)) < 1e-9
    tau = out.trajectory_time_s
    assert out.v == pytest.approx(core.trajectory.sample(tau + 0.5 * hold).v, rel=1e-9)


def run_irregular_loop(core: TrackerCore, t_end: float, rng: np.random.Generator,
                       dt_range: tuple[float, float]) -> tuple[list[TrackerOutput], np.ndarray]:
    """Unicycle driven by the core at random intervals (a command per pose, perfect pose)."""
    pose = core.trajectory.start_pose()
    outs, errs = [], []
    t, v, w = 0.0, 0.0, 0.0
    while t < t_end:
        core.on_pose(sample(t, pose, v, w))
        out = core.step(t)
        assert out is not None
        outs.append(out)
        errs.append(math.hypot(out.reference.x - pose[0], out.reference.y - pose[1]))
        v, w = out.v, out.w
        dt = float(rng.uniform(*dt_range))
        pose = unicycle_arc(pose, v, w, dt)
        t += dt
    return outs, np.array(errs)


@pytest.mark.parametrize("kind", ["figure_eight", "rounded_rectangle"])
def test_irregular_intervals_track_to_the_millimetre(kind: str) -> None:
    """Commands at random 2..20 ms intervals (pose trigger with a watchdog at 50 Hz): the
    actual dt goes into trajectory time, the acceleration limits and the feedforward."""
    core = TrackerCore(ideal(trajectory=kind))
    outs, errs = run_irregular_loop(core, core.trajectory.duration_s + 1.0,
                                    np.random.default_rng(7), (0.002, 0.02))
    assert outs[-1].status is Status.FINISHED and outs[-1].v == 0.0
    assert np.max(errs) < 1.5e-3 and np.sqrt(np.mean(errs**2)) < 0.5e-3
    cfg = core.config
    for prev, out in zip(outs[:-1], outs[1:], strict=True):
        assert abs(out.v - prev.v) <= cfg.max_linear_accel_m_s2 * out.dt_s + 1e-12
        assert abs(out.w - prev.w) <= cfg.max_angular_accel_rad_s2 * out.dt_s + 1e-12
    dts = np.array([o.dt_s for o in outs])
    tracking = np.array([o.status is Status.TRACKING for o in outs])
    taus = np.array([o.trajectory_time_s for o in outs])
    assert np.allclose(np.diff(taus)[tracking[1:]][1:], dts[1:][tracking[1:]][1:], atol=1e-12)


# --- a path given at run time (/goal_path) ---------------------------------------------------
def test_a_malformed_or_infeasible_path_is_refused_with_its_reason() -> None:
    from agv_control.paths import TrajectoryError
    from agv_control.tracker_core import trajectory_from_path

    cfg = ideal()
    cases = [
        ([[0.0, 0.0]], "at least 2 distinct poses"),
        ([[0.0, 0.0], [0.0, 0.0]], "at least 2 distinct poses"),
        ([[0.0, 0.0], [math.nan, 1.0], [2.0, 0.0]], "pose 1 is not finite"),
        ([[0.0, 0.0], [2.0, 0.0], [0.0, 0.05]], "a cusp"),  # back on itself
    ]
    for pts, why in cases:
        with pytest.raises(TrajectoryError, match=why):
            trajectory_from_path(cfg, pts)
    # the wheels' limit: a line at 0.5 m/s needs 5 rad/s, a 90° bend through (1.5, 0.5)
    # 6.4 rad/s of the outer wheel (V_r (1 + κ s) / r at the lateral-acceleration bound)
    slow = ideal(trajectory="line", length_m=5.0, max_wheel_speed_rad_s=5.3)
    trajectory_from_path(slow, [[0.0, 0.0], [3.0, 0.0]])
    with pytest.raises(TrajectoryError, match="6.4.* rad/s of a wheel, above max_wheel_speed"):
        trajectory_from_path(slow, [[0.0, 0.0], [1.0, 0.0], [1.5, 0.5], [1.5, 1.0]])


def test_a_path_given_while_tracking_is_joined_from_the_pose_and_tracked_to_its_end() -> None:
    """Half way along a line, at cruise speed, a new path (an L, starting 1 m to the side)
    replaces it: the reference starts at the AGV as it faces (within 0.1 rad: the spline's
    natural end condition bends the lead a little) and at its speed, the command goes on
    within the acceleration limits (no stop at the switch), the AGV reaches the path's end
    within 2 cm and stops there; the wheel and acceleration limits hold throughout."""
    from agv_control.tracker_core import trajectory_from_path

    core = line_core(length_m=8.0)
    outs, poses, _ = run_closed_loop(core, core.trajectory.start_pose(), 8.0)
    cfg = core.config
    pose, last = poses[-1], outs[-1]
    pose = unicycle_arc(pose, last.v, last.w, DT)  # where the last command took it
    assert pose[0] > 2.0 and last.v > 0.9 * cfg.cruise_speed_m_s
    goal = np.array([[pose[0] + 1.5, pose[1] + 1.0], [pose[0] + 3.0, pose[1] + 1.0],
                     [pose[0] + 3.0, pose[1] + 3.0]])
    traj = trajectory_from_path(cfg, goal, pose, start_speed_m_s=last.v)
    np.testing.assert_allclose(traj.start_pose()[:2], pose[:2], atol=1e-9)
    assert abs(traj.start_pose()[2] - pose[2]) < 0.1
    assert traj.sample(0.0).v == pytest.approx(last.v)
    core.follow(traj)
    outs2, poses2, errs2 = run_closed_loop(core, pose, traj.duration_s + 2.0,
                                           t0=round(8.0, 9), twist=(last.v, last.w))
    assert all(o.status in (Status.TRACKING, Status.FINISHED) for o in outs2)
    assert outs2[-1].status is Status.FINISHED
    assert np.linalg.norm(poses2[-1][:2] - goal[-1]) < 0.02
    assert np.max(errs2) < 0.02
    peak = max(max_wheel_speed(o.v, o.w, 0.1, 0.25) for o in outs2)
    assert peak <= cfg.max_wheel_speed_rad_s + 1e-9
    for prev, out in zip([last, *outs2[:-1]], outs2, strict=True):
        assert abs(out.v - prev.v) <= cfg.max_linear_accel_m_s2 * DT + 1e-9
        assert abs(out.w - prev.w) <= cfg.max_angular_accel_rad_s2 * DT + 1e-9


def test_a_cancel_brakes_within_the_limits_and_holds_zero() -> None:
    """cancel() at cruise speed: V falls by at most max_linear_accel_m_s2·dt a tick, to zero
    in v0/a (+ a tick) over at most v0²/(2a) (+ a tick's travel), then zero is held (status
    canceled) until a new path; a new trajectory then drives again."""
    core = line_core(length_m=8.0)
    outs, poses, _ = run_closed_loop(core, core.trajectory.start_pose(), 5.0)
    cfg = core.config
    last = outs[-1]
    v0, a = last.v, cfg.max_linear_accel_m_s2
    assert v0 > 0.4
    pose = unicycle_arc(poses[-1], last.v, last.w, DT)
    core.cancel()
    outs2, poses2, _ = run_closed_loop(core, pose, 3.0, t0=5.0, twist=(last.v, last.w))
    assert all(o.status is Status.CANCELED for o in outs2)
    vs = np.array([last.v] + [o.v for o in outs2])
    assert np.all(np.diff(vs) <= 1e-12) and np.all(np.diff(vs) >= -a * DT - 1e-9)
    stopped = int(np.argmax(vs == 0.0))
    assert vs[stopped] == 0.0 and stopped * DT <= v0 / a + DT + 1e-9
    assert np.all(vs[stopped:] == 0.0) and all(o.w == 0.0 for o in outs2[stopped:])
    travel = float(np.hypot(*(poses2[-1][:2] - pose[:2])))
    assert travel <= v0 * v0 / (2.0 * a) + v0 * DT
    core.follow(core.trajectory)  # a new path: it drives again
    out = core.step(8.0 + DT)
    assert out is not None and out.status is not Status.CANCELED


def test_a_path_goal_reports_its_progress_and_ends_as_reached_canceled_or_stopped() -> None:
    """agv_control.follow_path.PathGoal on a 3 m line goal from rest: the distance remaining
    falls from 3 m (the path's arc length) to 0, the goal ends REACHED once the AGV stands
    at its end; canceled under way, it ends CANCELED only when the brake is done; an
    off_path stop ends it STOPPED with the cause, other stops do not end it."""
    from agv_control.follow_path import GoalCode, PathGoal
    from agv_control.safety import Fault
    from agv_control.tracker_core import trajectory_from_path

    core = line_core(length_m=8.0)
    start = core.trajectory.start_pose()
    end_xy = start[:2] + 3.0 * np.array([math.cos(start[2]), math.sin(start[2])])
    core.on_pose(sample(0.0, start))
    traj = trajectory_from_path(core.config, [start[:2], end_xy], core.pose)
    core.follow(traj)
    goal = PathGoal(traj)
    assert goal.distance_remaining_m(0.0) == pytest.approx(3.0, abs=1e-6)
    assert goal.distance_to_goal_m(start) == pytest.approx(3.0, abs=1e-9)
    outs, poses, _ = run_closed_loop(core, start, traj.duration_s + 1.0)
    remaining = [goal.progress(o, p).distance_remaining_m for o, p in zip(outs, poses,
                                                                          strict=True)]
    assert remaining[0] == pytest.approx(3.0, abs=1e-6) and remaining[-1] == 0.0
    assert np.all(np.diff(remaining) <= 1e-12)
    ends = [goal.outcome(o, p) for o, p in zip(outs, poses, strict=True)]
    first = next(i for i, e in enumerate(ends) if e is not None)
    assert outs[first].status is Status.FINISHED and all(e is None for e in ends[:first])
    reached = ends[first]
    assert reached is not None and reached.code is GoalCode.REACHED
    assert reached.distance_to_goal_m < 0.01

    core2 = line_core(length_m=8.0)
    core2.on_pose(sample(0.0, start))
    core2.follow(traj)
    goal2 = PathGoal(traj)
    outs, poses, _ = run_closed_loop(core2, start, 2.0)
    assert outs[-1].v > 0.2
    goal2.canceling = True
    core2.cancel()
    outs, poses, _ = run_closed_loop(core2, poses[-1], 2.0, t0=2.0,
                                     twist=(outs[-1].v, outs[-1].w))
    ends = [goal2.outcome(o, p) for o, p in zip(outs, poses, strict=True)]
    first = next(i for i, e in enumerate(ends) if e is not None)
    assert outs[first].v == 0.0 and all(o.v > 0.0 for o in outs[:first])
    canceled = ends[first]
    assert canceled is not None and canceled.code is GoalCode.CANCELED

    stopped = dataclasses.replace(outs[0], status=Status.FAULT, cause=Fault.OFF_PATH.value,
                                  detail="the AGV stands 0.8 m from the trajectory")
    end = PathGoal(traj).outcome(stopped, start)
    assert end is not None and end.code is GoalCode.STOPPED and "0.8 m" in end.reason
    held = dataclasses.replace(stopped, cause=Fault.FOLLOWING_ERROR.value)
    assert PathGoal(traj).outcome(held, start) is None  # it re-joins by itself


def test_a_path_goal_cruise_speed_is_checked() -> None:
    from agv_control.paths import TrajectoryError
    from agv_control.tracker_core import trajectory_from_path

    cfg = ideal()
    pts = [[0.0, 0.0], [3.0, 0.0]]
    slow = trajectory_from_path(cfg, pts, cruise_speed_m_s=0.2)
    assert max(slow.sample(t).v for t in np.linspace(0.0, slow.duration_s, 200)) <= 0.2 + 1e-9
    for bad in (0.0, -1.0, math.nan, 11.0):
        with pytest.raises(TrajectoryError, match="cruise_speed_m_s"):
            trajectory_from_path(cfg, pts, cruise_speed_m_s=bad)
