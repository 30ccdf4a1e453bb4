"""The window decisions of ``estimator: smoother`` (agv_slam/smoother_revision.py) on
hand-made windows: a pairing whose post-fit residual leaves the gate is taken back and
re-paired only where one landmark fits; converged landmarks merge; a landmark whose rejected
sightings recede is removed, one whose rejected sightings scatter is not."""

from __future__ import annotations

from collections import deque

import numpy as np

from agv_slam.observation_model import predict_range_bearing
from agv_slam.smoother_revision import MOVING_MIN_REJECTS, Measurement, WindowTest, revise

R = np.diag((0.01 ** 2, 0.005 ** 2))
MOUNT = (0.0, 0.0, 0.0)
TEST = WindowTest(gate_chi2=9.21, R=R, mount=MOUNT, lag_s=5.0, min_separation_m=0.1,
                  allow_changes=True)
POSE = np.zeros(3)


def _z(point: tuple[float, float]) -> np.ndarray:
    return predict_range_bearing(POSE, np.array([point]), MOUNT)[0][0]


def test_a_pairing_off_the_gate_is_taken_back_and_re_paired_with_the_one_it_fits() -> None:
    lms = {0: np.array([3.0, 1.0]), 1: np.array([4.0, -1.0])}
    meas = {10: Measurement(7, 0, _z((4.0, -1.0)), 1.0),  # landmark 1's detection on 0
            11: Measurement(7, 1, _z((4.0, -1.0)) + (0.05, 0.0), 1.0)}  # 5 sigma: off
    rejects: dict[int, deque[tuple[float, float]]] = {}
    out = revise(meas, {7: POSE}, lms, {0: 5, 1: 5}, rejects, set(), 1.0, TEST)
    assert sorted(out.remove) == [10, 11] and out.rejected == 2
    # factor 10 fits landmark 1 exactly: re-paired; 11 fits none (5 sigma in range): dropped
    assert [(m.pose, m.landmark) for m in out.add] == [(7, 1)]
    assert out.drop == [] and not meas
    assert [len(rejects[i]) for i in (0, 1)] == [1, 1]


def test_a_measurement_two_landmarks_fit_is_not_re_paired() -> None:
    # two landmarks 1.5 cm apart at 3 m (inside one gate), merging off (separation 0)
    lms = {0: np.array([3.0, 0.0]), 1: np.array([3.0, 0.015]), 2: np.array([5.0, 2.0])}
    meas = {1: Measurement(7, 2, _z((3.0, 0.0075)), 1.0)}
    test = WindowTest(9.21, R, MOUNT, 5.0, 0.0, True)
    out = revise(meas, {7: POSE}, lms, {}, {}, set(), 1.0, test)
    assert out.remove == [1] and out.add == []


def test_converged_landmarks_merge_into_the_one_matched_more_often() -> None:
    lms = {0: np.array([3.0, 0.0]), 1: np.array([3.05, 0.0])}
    z = _z((3.0, 0.0))
    meas = {1: Measurement(7, 1, z, 1.0), 2: Measurement(8, 0, z, 1.1)}
    out = revise(meas, {7: POSE, 8: POSE}, lms, {0: 9, 1: 2}, {}, set(), 1.1, TEST)
    assert out.merged == 1 and out.drop == [1]
    assert 1 in out.remove and [(m.pose, m.landmark) for m in out.add] == [(7, 0)]


def _streak(distances: list[float]) -> set[int]:
    """Landmark 0 at (3, 0), kept once at t = 0; rejections at these distances after."""
    lms = {0: np.array([3.0, 0.0])}
    meas = {1: Measurement(1, 0, _z((3.0, 0.0)), 0.0)}
    rejects = {0: deque((0.1 * (k + 1), d) for k, d in enumerate(distances))}
    out = revise(meas, {1: POSE}, lms, {0: 1}, rejects, set(), 1.0, TEST)
    return set(out.drop)


def test_a_landmark_whose_rejected_sightings_recede_is_removed_as_moving() -> None:
    assert MOVING_MIN_REJECTS == 3
    assert _streak([0.10, 0.15, 0.22]) == {0}  # receding: a standing object drove off
    assert _streak([0.15, 0.10, 0.22]) == set()  # scattered: noise, kept
    assert _streak([0.10, 0.15]) == set()  # too few


def test_failing_landmarks_are_removed_with_their_window_factors_unless_frozen() -> None:
    lms = {0: np.array([3.0, 0.0]), 4: np.array([5.0, 1.0])}
    meas = {1: Measurement(7, 4, _z((5.0, 1.0)), 1.0)}
    out = revise(dict(meas), {7: POSE}, lms, {}, {}, {4}, 1.0, TEST)
    assert out.drop == [4] and out.remove == [1]
    frozen = WindowTest(9.21, R, MOUNT, 5.0, 0.1, False)
    out = revise(dict(meas), {7: POSE}, lms, {}, {}, {4}, 1.0, frozen)
    assert out.drop == [] and out.remove == []
