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
from agv_slam.landmark_lifecycle import LandmarkLife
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
    counted; a set of detections that match nothing is (what a lost filter sees)."""
    mon = ConsistencyMonitor(lost_log_odds=4.6)
    mon.on_lost_evidence(3.0, 4, 0)
    for _ in range(10):
        mon.on_lost_evidence(3.0, 4, 0, detections=0)
    assert mon.health().level is DiagnosticLevel.OK and mon.lost_cusum == 3.0
    mon.on_lost_evidence(1.7, 4, 0, detections=2)
    h = mon.health()
    assert h.cause == "lost" and "0 of 4 in the last set" in h.message


def test_the_lost_cusum_forgets_good_looks_and_latches_until_cleared() -> None:
    """Page's CUSUM: S = max(0, S + llr); matches (negative evidence) bring it back to 0, not
    below, so a good past does not hide a kidnap; lost at 4.6, latched until clear()."""
    mon = ConsistencyMonitor(lost_log_odds=4.6)
    for _ in range(50):
        mon.on_lost_evidence(-2.0, 5, 5)
    assert mon.lost_cusum == 0.0
    mon.on_lost_evidence(2.5, 4, 0)
    mon.on_lost_evidence(-1.0, 4, 3)
    mon.on_lost_evidence(2.0, 4, 0)
    assert mon.lost_cusum == pytest.approx(3.5) and mon.health().level is DiagnosticLevel.OK
    mon.on_lost_evidence(1.1, 4, 0)
    assert mon.health().cause == "lost"
    for _ in range(5):  # landmarks mapped since then match: still lost (latched)
        mon.on_lost_evidence(-5.0, 5, 5)
    assert mon.health().cause == "lost"
    mon.clear()
    assert mon.health().level is DiagnosticLevel.OK and mon.lost_cusum == 0.0


def _life_with(rates: list[float], looks: float = 100.0) -> LandmarkLife:
    """Established landmarks (one per rate) looked at ``looks`` times, matched at ``rate``,
    last looked at t = 0 (full looks from t = 0.2 s on)."""
    life = LandmarkLife(SlamConfig(), len(rates))
    life.looks[:] = looks
    life.hits[:] = looks * np.asarray(rates)
    life.matched[:] = 100
    life.last_look_s[:] = 0.0
    return life


def test_lost_evidence_is_the_log_likelihood_ratio_of_each_landmarks_own_rate() -> None:
    """Hand-derived: a near rod always matched has the rate (99 + 2 * 0.999) / 102, bounded
    at 0.99; a far one matched half the time (50 + 2 * 0.848) / 102 = 0.5068 at 7 m (Pd 0.848
    there). A scan's log-likelihood ratio of map against chance (0.1) is r = sum of
    log(rate / 0.1) over the matched and log((1 - rate) / 0.9) over the missed; what the scan
    says for lost is -log(0.98 exp(r) + 0.02) (one scan in 50 may fail to associate as a
    whole), at most log 50 = 3.9; a look 0.04 s after the last (25 Hz) weighs 0.2."""
    life = _life_with([0.99, 0.5])
    vis = np.array([True, True])
    est = np.array([True, True])
    ranges = np.array([1.5, 7.0])
    far = (50.0 + 2 * 0.848) / 102.0

    def says(r: float) -> float:
        return -math.log(0.98 * math.exp(r) + 0.02)

    near_missed = math.log(0.01 / 0.9) + math.log(far / 0.1)
    assert life.lost_evidence(vis, [1], ranges, 1.0, est) == pytest.approx(says(near_missed))
    both = math.log(0.99 / 0.1) + math.log(far / 0.1)
    assert life.lost_evidence(vis, [0, 1], ranges, 1.0, est) == pytest.approx(says(both))
    assert says(both) < -3.0 < 0.0 < says(near_missed) < math.log(50.0)
    life.last_look_s[:] = 0.96
    none = math.log(0.01 / 0.9) + math.log((1.0 - far) / 0.9)
    assert life.lost_evidence(vis, [], ranges, 1.0, est) == pytest.approx(0.2 * says(none))
    assert 0.2 * says(none) < 0.2 * math.log(50.0)  # one scan never latches alone
    # not established: no evidence
    assert life.lost_evidence(vis, [], ranges, 1.0, np.array([False, False])) == 0.0


def test_far_rods_between_beams_do_not_latch_lost_and_a_kidnap_does() -> None:
    """The (visible, matched) pattern of a hard-profile run on a good pose (4 far rods at
    1 deg, often between two beams: matched in about half their looks) at 25 Hz: no lost;
    then a kidnap (none matched) latches within 1 s."""
    life = _life_with([0.45, 0.5, 0.55, 0.4])
    mon = ConsistencyMonitor()
    vis, est, ranges = np.ones(4, dtype=bool), np.ones(4, dtype=bool), np.full(4, 6.5)
    pattern = [3, 2, 4, 2, 1, 2, 2, 3, 1, 1, 0, 0, 2, 1, 1] * 20  # matched per set (12 s)
    t = 0.0
    for m in pattern:
        t += 0.04
        matched = list(range(m))
        mon.on_lost_evidence(life.lost_evidence(vis, matched, ranges, t, est), 4, m)
        life.record_scan(vis, matched, ranges, t)
    assert mon.health().level is DiagnosticLevel.OK
    sets = 0
    while mon.health().cause != "lost":
        t += 0.04
        mon.on_lost_evidence(life.lost_evidence(vis, [], ranges, t, est), 4, 0)
        life.record_scan(vis, [], ranges, t)
        sets += 1
    assert sets <= 25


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
    assert kidnap[0] <= t_lost <= kidnap[0] + 0.4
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
    assert kidnap[0] <= t_lost <= kidnap[0] + 0.4
    assert t_lost < t_back <= t_lost + 2.0
    assert pipe.stats.recoveries == 1 and not lost[t > t_back].any()
    assert np.nanmax(errors[t >= t_back, 0]) < 0.05
    assert np.nanmax(errors[t >= t_back, 1]) < math.radians(1.0)
    kidnapped = errors[(t >= kidnap[0]) & (t <= t_lost)]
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
