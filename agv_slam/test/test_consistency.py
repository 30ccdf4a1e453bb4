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


def test_an_empty_detection_set_is_no_evidence_of_being_lost() -> None:
    """A blinded laser (a person in front of it) sees nothing: sets of no detection are not
    counted, so the window is the last 3 sets that saw something; a set of detections that
    match nothing is counted (what a lost filter sees)."""
    mon = ConsistencyMonitor(match_window=3, match_min_visible=6, min_match_share=0.1)
    mon.on_matches(5, 4)
    mon.on_matches(4, 1)
    for _ in range(10):
        mon.on_matches(4, 0, detections=0)
    assert mon.health().level is DiagnosticLevel.OK  # window 5 + 4 visible, 5 matched
    mon.on_matches(4, 0, detections=2)
    assert mon.health().level is DiagnosticLevel.OK  # 5 of 13 matched
    mon.on_matches(4, 0, detections=1)  # detections that match nothing: 1 of 12 matched
    h = mon.health()
    assert h.cause == "lost" and "1 of the 12 established landmarks" in h.message


def test_match_starvation_latches_lost_until_cleared() -> None:
    mon = ConsistencyMonitor(match_window=3, match_min_visible=6, min_match_share=0.1)
    for _ in range(3):
        mon.on_matches(5, 5)
    mon.on_matches(4, 0)
    mon.on_matches(4, 0)
    assert mon.health().level is DiagnosticLevel.OK  # 5 of 13 matched: 0.38
    mon.on_matches(1, 0)  # the window is the last 3 sets: 4 + 4 + 1 = 9 visible, 0 matched
    assert mon.health().cause == "lost"
    mon2 = ConsistencyMonitor(match_window=3, match_min_visible=10, min_match_share=0.1)
    for v in (4, 4, 1):
        mon2.on_matches(v, 0)
    assert mon2.health().level is DiagnosticLevel.OK  # 9 < 10: too few to judge
    mon2.on_matches(6, 0)  # window 4 + 1 + 6 = 11
    h = mon2.health()
    assert h.level is DiagnosticLevel.ERROR and h.cause == "lost"
    assert "0 of the 11 established landmarks" in h.message
    for _ in range(5):  # landmarks mapped since then match: still lost (latched)
        mon2.on_matches(5, 5)
    assert mon2.health().cause == "lost"
    mon2.clear()
    assert mon2.health().level is DiagnosticLevel.OK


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


def test_the_hard_profile_window_rides_out_far_rods_between_beams() -> None:
    """The (predicted visible, matched) sets of a hard-profile run on a correct pose (2.5 cm
    off, 4 far rods, at 1 deg resolution often between two beams for many scans): 3 sets
    latch ``lost`` (the CI failure), the hard profile's 25 sets judged from 20 predicted
    visible do not; a kidnap afterwards (no match at all) still latches, 18 sets (0.72 s at 25 Hz)
    after it."""
    run = [(4, 3), (4, 2), (4, 4), (4, 2), (4, 1), (4, 2), (4, 2), (4, 3), (4, 1), (4, 1),
           (4, 0), (4, 0)]
    short = ConsistencyMonitor(match_window=3, match_min_visible=6, min_match_share=0.1)
    hard = ConsistencyMonitor(match_window=25, match_min_visible=20, min_match_share=0.1)
    for v, m in run:
        short.on_matches(v, m)
        hard.on_matches(v, m)
    assert short.health().cause == "lost"  # 1 of 12 over the last 3 sets
    assert hard.health().level is DiagnosticLevel.OK  # 21 of 48
    for v, m in [(4, 2), (4, 1), (4, 1)] * 5:  # the pose stays good
        hard.on_matches(v, m)
    assert hard.health().level is DiagnosticLevel.OK
    kidnapped = 0
    while hard.health().cause != "lost":
        hard.on_matches(4, 0)
        kidnapped += 1
    assert kidnapped == 18  # 7 good sets left in the window: 9 of 100 matched < 0.1
