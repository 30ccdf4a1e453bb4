"""The EKF's consistency monitor: χ² bounds, each verdict, and the map frozen on ERROR."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agv_msgs_py.conventions import DiagnosticLevel
from agv_msgs_py.geometry import wrap_angle
from agv_slam.chi2 import chi2_quantile
from agv_slam.consistency import ConsistencyMonitor
from agv_slam.ekf import EkfSlam
from agv_slam.landmark_evidence import EvidenceModel, LandmarksConfig, OnMapEvidence
from agv_slam.slam_config import SlamConfig
from agv_slam.slam_pipeline import SlamPipeline
from tests.support import evaluation as ev


@pytest.mark.parametrize(("p", "dof", "table"), [(0.999, 100, 149.449), (0.999, 40, 73.402),
                                                 (0.99, 20, 37.566), (0.95, 10, 18.307)])
def test_chi2_quantile_matches_the_tables(p: float, dof: int, table: float) -> None:
    assert chi2_quantile(p, dof) == pytest.approx(table, rel=2e-3)


def test_chi2_quantile_two_dof_is_exact() -> None:
    assert chi2_quantile(0.99, 2) == pytest.approx(-2.0 * math.log(0.01), rel=1e-12)
    with pytest.raises(ValueError, match="dof must be > 0"):
        chi2_quantile(0.9, 0)


def test_consistent_nis_is_ok_inflated_nis_is_an_error() -> None:
    rng = np.random.default_rng(0)
    mon = ConsistencyMonitor(window=50, min_updates=20)
    assert mon.health().level is DiagnosticLevel.OK  # too few updates to judge
    for _ in range(50):
        mon.on_updates(list(rng.chisquare(2, size=2)))  # a consistent filter: NIS ~ chi2(2)
    h = mon.health()
    assert h.level is DiagnosticLevel.OK and h.nis_mean == pytest.approx(2.0, abs=0.6)
    assert h.nis_bound == pytest.approx(149.449 / 50, rel=2e-3)
    for _ in range(25):  # over-confident by 2x in the standard deviation: NIS x4
        mon.on_updates(list(4.0 * rng.chisquare(2, size=2)))
    h = mon.health()
    assert h.level is DiagnosticLevel.ERROR and h.cause == "inconsistent"
    assert "mean NIS" in h.message
    for _ in range(50):  # consistent again: back to OK once the window has moved on
        mon.on_updates(list(rng.chisquare(2, size=2)))
    assert mon.health().level is DiagnosticLevel.OK


def test_late_detections_warn_and_a_large_covariance_is_lost() -> None:
    mon = ConsistencyMonitor(window=10, min_updates=10, late_share=0.2, lost_trace_m2=1.0)
    mon.on_late()
    assert mon.health().level is DiagnosticLevel.OK  # one late detection of one: too few to judge
    for k in range(10):
        mon.on_late() if k % 3 == 0 else mon.on_updates([2.0])
    h = mon.health()
    assert h.level is DiagnosticLevel.WARN and h.cause == "overload" and h.late_share == pytest.approx(0.4)
    mon.on_pose_covariance(1.5)
    assert mon.health().level is DiagnosticLevel.ERROR and mon.health().cause == "lost"
    mon.on_pose_covariance(math.nan)
    assert mon.health().cause == "lost"


def test_no_new_landmark_while_not_allowed() -> None:
    ekf = EkfSlam(SlamConfig(landmarks=ev.FIRST_SIGHTING))
    rep = ekf.observe([[2.0, 0.1]], 0.0, allow_new=False)
    assert rep.initialized == () and rep.refused == 1 and ekf.n_landmarks == 0
    rep = ekf.observe([[2.0, 0.1]], 0.1)
    assert len(rep.initialized) == 1 and ekf.n_landmarks == 1


def test_the_pipeline_freezes_the_map_while_its_status_is_error() -> None:
    pipe = SlamPipeline(SlamConfig(landmarks=ev.FIRST_SIGHTING, initial_sigma_xy_m=1.0))  # trace 2 m^2
    pipe.on_wheel_state(0, 0.0, 0.0)
    assert pipe.health().level is DiagnosticLevel.ERROR and pipe.health().cause == "lost"
    pipe.on_wheel_state(20_000_000, 0.0, 0.0)
    assert pipe.on_landmarks(20_000_000, [[2.0, 0.0]])
    assert pipe.ekf.n_landmarks == 0  # refused: a lost filter would map a ghost


#: the default detection profile's near bin: Pd 1 and Pf 0, each held 1e-3 inside (0, 1)
NEAR_HIT = math.log(0.999 / 0.001)
NEAR_MISS = -NEAR_HIT
SCAN_S = 0.04  # 25 Hz: a scan is 0.2 of a look (LOOK_INTERVAL_S = 0.2 s)


def _sets(mon: ConsistencyMonitor, sets: list[tuple[list[float], list[bool]]], t0: float,
          detections: int = 1) -> float:
    """Feed detection sets (predicted ranges, matched) one scan apart; returns the last time."""
    model = EvidenceModel(mon.landmarks)
    t = t0
    for ranges, hit in sets:
        mon.on_matches(len(ranges), sum(hit), model.map_match_evidence(ranges, hit), t,
                       detections=detections)
        t += SCAN_S
    return t - SCAN_S


def test_the_map_evidence_of_one_look_is_the_sum_of_the_landmarks_evidence() -> None:
    """Hand values on the default profile: near (Pd 1, Pf 0) ±log(999); far bin (6 to 7.5 m,
    Pd 0.848) a match log(0.848 / 0.001), a miss log(0.152 / 0.999); a match just outside
    the profile counts in the nearest bin, a miss there is no look."""
    model = EvidenceModel(LandmarksConfig())
    far_hit, far_miss = math.log(0.848 / 0.001), math.log(0.152 / 0.999)
    assert model.map_match_evidence([1.0, 7.0], [True, False]) == pytest.approx(
        NEAR_HIT + far_miss, rel=1e-12)
    assert model.map_match_evidence([7.6, 7.6, 0.1], [True, False, False]) == pytest.approx(
        far_hit, rel=1e-12)
    assert model.map_match_evidence([], []) == 0.0


def test_on_map_evidence_weighs_looks_by_time_and_clamps() -> None:
    """A set's evidence counts min(1, dt / 0.2 s); the log-odds stays within ±12 and says lost
    at −4.6."""
    on = OnMapEvidence(LandmarksConfig())
    assert on.log_odds == 12.0 and not on.lost
    assert not on.add(-10.0, 0.0)  # the first look counts fully: 12 − 10
    assert on.log_odds == pytest.approx(2.0)
    assert not on.add(-10.0, 0.04)  # 0.2 of a look
    assert on.log_odds == pytest.approx(0.0)
    assert on.add(-10.0, 1.0)  # a full look (dt ≥ 0.2 s)
    assert on.log_odds == pytest.approx(-10.0) and on.lost
    on.add(-100.0, 2.0)
    assert on.log_odds == -12.0
    on.reset()
    assert on.log_odds == 12.0 and not on.lost


def test_an_empty_detection_set_is_no_evidence_of_being_lost() -> None:
    """A blinded laser (a person in front of it) sees nothing: sets of no detection are not
    counted however many landmarks they predict; a set of detections that match nothing is
    counted (what a lost filter sees)."""
    mon = ConsistencyMonitor()
    near3 = [1.0, 2.0, 3.0]
    t = _sets(mon, [(near3, [True] * 3)], 0.0)
    _sets(mon, [(near3, [False] * 3)] * 50, t + SCAN_S, detections=0)
    assert mon.health().level is DiagnosticLevel.OK and mon.on_map.log_odds == 12.0
    # detections matching nothing, one full look (dt >= 0.2 s): 3 near misses, 12 − 20.7
    _sets(mon, [(near3, [False] * 3)], t + 50 * SCAN_S, detections=1)
    h = mon.health()
    assert mon.on_map.log_odds == pytest.approx(12.0 + 3 * NEAR_MISS)
    assert h.cause == "lost" and "0 of the 3 established landmarks" in h.message


def test_match_starvation_latches_lost_until_cleared() -> None:
    """One near rod in view, matched, then missed at 25 Hz: each scan takes 0.2 × log(999)
    from the log-odds, from 12 to −4.6 in ceil(16.6 / 1.38) = 13 scans (0.52 s)."""
    mon = ConsistencyMonitor()
    t = _sets(mon, [([1.5], [True])] * 10, 0.0)
    scans = 0
    while mon.health().cause != "lost":
        t = _sets(mon, [([1.5], [False])], t + SCAN_S)
        scans += 1
        assert scans < 100
    assert scans == math.ceil((12.0 + 4.6) / (0.2 * NEAR_HIT))
    assert mon.health().level is DiagnosticLevel.ERROR
    t = _sets(mon, [([1.5], [True])] * 20, t + SCAN_S)  # landmarks mapped since: still lost
    assert mon.health().cause == "lost"
    mon.clear()
    assert mon.health().level is DiagnosticLevel.OK


def _run(lap: ev.LapData, cfg: SlamConfig
         ) -> tuple[list[tuple[float, str]], list[int], np.ndarray, SlamPipeline]:
    """(time [s], cause) after each wheel state, the map size and the published estimate's
    position [m] and yaw [rad] errors at each (NaN: held), stamp order; and the pipeline."""
    pipe = SlamPipeline(cfg)
    causes: list[tuple[float, str]] = []
    sizes: list[int] = []
    errors: list[tuple[float, float]] = []
    j = 0
    for k, t in enumerate(lap.wheel_stamps_ns):
        while j < lap.det_stamps_ns.size and lap.det_stamps_ns[j] <= t:
            pipe.on_landmarks(int(lap.det_stamps_ns[j]), lap.detections[j])
            j += 1
        est = pipe.on_wheel_state(int(t), float(lap.left[k]), float(lap.right[k]))
        causes.append((1e-9 * float(t), pipe.health().cause))
        sizes.append(pipe.ekf.n_landmarks)
        errors.append((math.nan, math.nan) if est is None or est.stamp_ns != t else (
            float(np.hypot(*(est.pose[:2] - lap.true_poses[k, :2]))),
            abs(wrap_angle(float(est.pose[2] - lap.true_poses[k, 2])))))
    return causes, sizes, np.array(errors), pipe


def _health_over(lap: ev.LapData, cfg: SlamConfig) -> tuple[list[tuple[float, str]], list[int]]:
    """(time [s], cause) after each wheel state and the map size at each, stamp order."""
    causes, sizes, _, _ = _run(lap, cfg)
    return causes, sizes


@pytest.mark.parametrize("kidnap", [(20.0, 1.0, 0.0, 0.0), (20.0, 0.0, 0.0, 0.5),
                                    (20.0, -2.0, 1.5, 2.0)])
def test_a_kidnapped_filter_reports_lost_at_once_and_keeps_its_map(
        kidnap: tuple[float, float, float, float]) -> None:
    """Carried off without its wheels turning (1 m aside, turned 0.5 rad, both): the old map
    stops matching; within 0.4 s (4 detection sets at 10 Hz) the status is ERROR 'lost',
    before a ghost landmark enters or a real one is deleted, and (recovery off) it stays
    lost."""
    cfg = ev.lap_config(map__recover_when_lost=False)
    causes, sizes = _health_over(ev.synthetic_lap(cfg, np.random.default_rng(3), duration_s=30.0,
                                                  kidnap=kidnap), cfg)
    t_lost = next(t for t, cause in causes if cause == "lost")
    assert kidnap[0] < t_lost <= kidnap[0] + 0.4
    before = sizes[next(k for k, (t, _) in enumerate(causes) if t >= kidnap[0]) - 1]
    assert set(sizes[next(k for k, (t, _) in enumerate(causes) if t >= kidnap[0]):]) == {before}
    assert all(cause == "lost" for t, cause in causes if t >= t_lost)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nominal_laps_never_starve(seed: int) -> None:
    cfg = ev.lap_config()
    causes, sizes = _health_over(ev.synthetic_lap(cfg, np.random.default_rng(seed),
                                                  duration_s=30.0), cfg)
    assert {cause for _, cause in causes} == {""} and sizes[-1] >= 10


@pytest.mark.parametrize("kidnap", [(20.0, 1.0, 0.0, 0.0), (20.0, 0.0, 0.0, 0.5),
                                    (20.0, -2.0, 1.5, 2.0)])
def test_a_kidnapped_filter_relocalizes_on_its_own_map_and_resumes(
        kidnap: tuple[float, float, float, float]) -> None:
    """The same kidnaps with recovery on (the default): lost within 0.4 s, then re-seated by
    a relocalization on its own map within 2 s: the pose back within 5 cm of the truth, the
    status OK again, the map unchanged through the episode, and what it maps afterwards
    lands on the rods."""
    cfg = ev.lap_config()
    lap = ev.synthetic_lap(cfg, np.random.default_rng(3), duration_s=30.0, kidnap=kidnap)
    causes, sizes, errors, pipe = _run(lap, cfg)
    t = np.array([c[0] for c in causes])
    lost = np.array([c[1] == "lost" for c in causes])
    t_lost = float(t[np.argmax(lost)])
    t_back = float(t[np.argmax(~lost & (t > t_lost))])
    print(f"\nkidnap {kidnap[1:]}: lost after {t_lost - kidnap[0]:.2f} s, re-seated "
          f"{t_back - t_lost:.2f} s later; then error max "
          f"{1e3 * np.nanmax(errors[t >= t_back, 0]):.1f} mm")
    assert kidnap[0] < t_lost <= kidnap[0] + 0.4
    assert t_lost < t_back <= t_lost + 2.0
    assert pipe.stats.recoveries == 1 and not lost[t > t_back].any()
    assert np.nanmax(errors[t >= t_back, 0]) < 0.05
    assert np.nanmax(errors[t >= t_back, 1]) < math.radians(1.0)
    kidnapped = errors[(t >= kidnap[0]) & (t < t_lost)]
    assert np.nanmin(np.maximum(kidnapped[:, 0] / 0.4, kidnapped[:, 1] / 0.4)) > 1.0  # real
    at = np.argmax(t >= kidnap[0])
    sizes_a = np.array(sizes)
    assert set(sizes_a[(t >= kidnap[0]) & (t <= t_back)]) == {sizes[at - 1]}
    # mapping resumed on the right pose: every landmark on its own rod, within 5 cm
    d = np.hypot(*(pipe.ekf.landmarks()[:, None] - lap.rods[None]).transpose(2, 0, 1))
    nearest = np.argmin(d, axis=1)
    assert np.max(np.min(d, axis=1)) < 0.05 and len(set(nearest)) == len(nearest)
    assert sizes[-1] >= sizes[at - 1]
    assert np.allclose(pipe.ekf.P, pipe.ekf.P.T) and np.linalg.eigvalsh(pipe.ekf.P).min() > -1e-12


def test_the_hard_profile_rides_out_far_rods_between_beams_and_still_finds_a_kidnap() -> None:
    """The (predicted visible, matched) sets of a hard-profile run on a correct pose (2.5 cm
    off, 4 rods at about 5 m, at 1 deg resolution often between two beams for many scans:
    Pd 0.535 there): the rule it replaced latched ``lost`` over its default 3 sets (a CI
    failure) and needed a 25-set window. From the detection profile a match at 5 m
    (+log(0.535 / 0.0012)) outweighs the 3 misses of a set (3 × log(0.465 / 0.9988)), and a
    kidnap afterwards (no match at all) still latches: at the default look interval (0.2 s,
    4 × 0.2 × 0.765 per scan) in ceil(16.6 / 0.612) = 28 scans (1.1 s); at the hard profile's
    measured miss memory (2 s, bringup/stack_hard.yaml) ten times later."""
    hard = LandmarksConfig(range_edges_m=(0.2, 2.6, 4.0, 6.0, 7.5),
                           detection_probability=(0.975, 0.855, 0.535, 0.409),
                           false_probability=(0.0004, 0.0011, 0.0012, 0.0011))
    run = [(4, 3), (4, 2), (4, 4), (4, 2), (4, 1), (4, 2), (4, 2), (4, 3), (4, 1), (4, 1),
           (4, 0), (4, 0)] + [(4, 2), (4, 1), (4, 1)] * 5
    miss = 4 * -math.log(0.465 / 0.9988)
    for look_s in (0.2, 2.0):
        mon = ConsistencyMonitor(landmarks=hard, look_interval_s=look_s)
        t = _sets(mon, [([5.0] * v, [True] * m + [False] * (v - m)) for v, m in run], 0.0)
        assert mon.health().level is DiagnosticLevel.OK and mon.on_map.log_odds == 12.0
        kidnapped = 0
        while mon.health().cause != "lost":
            t = _sets(mon, [([5.0] * 4, [False] * 4)], t + SCAN_S)
            kidnapped += 1
            assert kidnapped < 1000
        assert kidnapped == math.ceil((12.0 + 4.6) / (miss * SCAN_S / look_s))
    assert math.ceil((12.0 + 4.6) / (miss * 0.2)) == 28
