"""EkfSlam's seam for the compressed EKF (agv_slam/step_listener.py; EkfSlam.load_state,
append_landmarks, state_arrays, downdate_covariance): a listener hears each step with the
step's own terms and changes nothing; the state methods do what their contracts say."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from agv_slam.ekf import EkfSlam, SlamError
from agv_slam.slam_config import SlamConfig
from tests.support import evaluation as ev


class _Recorder:
    """A StepListener that keeps copies of what it is told."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple[Any, ...]]] = []

    def _keep(self, name: str, *args: Any) -> None:
        self.calls.append((name, tuple(np.array(a, copy=True) for a in args)))

    def predicted_pose(self, a02: float, a12: float) -> None:
        self._keep("predicted_pose", a02, a12)

    def predicted_calibrated(self, F: np.ndarray) -> None:
        self._keep("predicted_calibrated", F)

    def updated(self, cols: np.ndarray, H: np.ndarray, HP: np.ndarray, Linv: np.ndarray,
                w: np.ndarray, Ft: np.ndarray) -> None:
        self._keep("updated", cols, H, HP, Linv, w, Ft)

    def landmark_added(self, G_R: np.ndarray) -> None:
        self._keep("landmark_added", G_R)

    def landmarks_removed(self, drop: list[int]) -> None:
        self._keep("landmarks_removed", drop)


def _steps(e: EkfSlam) -> None:
    for z in ([3.0, 0.2], [4.0, -0.4], [4.05, -0.41], [30.0, 0.1]):
        e.add_landmark(z)
    e.predict(0.5, 0.2)
    e.update_batch([0, 1], [[2.9, 0.25], [3.9, -0.35]])  # update_pairs, all kept
    e.update(3, [29.0, 0.12])  # update_gated
    e.fuse_landmarks(1, 2)  # an update, then a removal
    e.marginalize_landmarks([2])


@pytest.mark.parametrize("calibrate", [False, True])
def test_a_listener_hears_each_step_and_changes_nothing(calibrate: bool) -> None:
    cfg = ev.slam_config({"noise.calibrate_odometry": calibrate})
    rec = _Recorder()
    heard, plain = EkfSlam(cfg, rec), EkfSlam(cfg)
    _steps(heard)
    _steps(plain)
    assert np.array_equal(heard.x, plain.x) and np.array_equal(heard.P, plain.P)
    names = [c[0] for c in rec.calls]
    predicted = "predicted_calibrated" if calibrate else "predicted_pose"
    assert names == ["landmark_added"] * 4 + [predicted] + ["updated"] * 3 + [
        "landmarks_removed", "landmarks_removed"]
    assert rec.calls[0][1][0].shape == (2, 3)
    if calibrate:
        assert rec.calls[4][1][0].shape == (3, 6)
    else:  # A_x[0, 2], A_x[1, 2] at the heading before the prediction
        _, A, _ = EkfSlam(cfg).motion_jacobians(0.5, 0.2)
        assert np.allclose([rec.calls[4][1][0], rec.calls[4][1][1]], [A[0, 2], A[1, 2]])
    o = heard.landmark_offset
    for _, (cols, H, HP, Linv, w, Ft) in rec.calls[5:8]:
        assert H.shape == (Linv.shape[0], cols.size) and HP.shape == Ft.shape
        assert HP.shape[1] == o + 8  # d at each update's prior (4 landmarks)
        np.testing.assert_allclose(Ft, Linv @ HP, rtol=0, atol=1e-15)
        assert w.shape == (Linv.shape[0],)
    assert [c[1][0].tolist() for c in rec.calls[8:]] == [[2], [2]]


def test_the_state_seam() -> None:
    src = EkfSlam(SlamConfig())
    for z in ([3.0, 0.2], [5.0, -0.4]):
        src.add_landmark(z)
    src.predict(0.3, 0.2)
    e = EkfSlam(SlamConfig())
    e.load_state(src.x, src.P, src.life.counters(np.arange(2)))
    assert np.array_equal(e.x, src.x) and np.array_equal(e.P, src.P)
    assert np.array_equal(e.landmark_existence()[1], src.landmark_existence()[1])
    with pytest.raises(SlamError, match="layout"):
        e.load_state(np.zeros(4), np.zeros((4, 4)), src.life.counters(np.arange(0)))
    idx = e.append_landmarks(3)
    assert idx.tolist() == [2, 3, 4] and e.n_landmarks == 5
    x, P = e.state_arrays()
    assert x.shape == (13,) and P.shape == (13, 13)
    assert not x[7:].any() and not P[7:].any() and not P[:, 7:].any()
    assert np.array_equal(e.landmark_existence()[0][2:], [0, 0, 0])
    P[7:, 7:] = np.eye(6)  # writable views of the filter's own state
    x[7:] = 1.0
    assert np.array_equal(e.landmarks()[2:], np.ones((3, 2)))
    assert np.array_equal(e.landmark_covariances()[4], np.eye(2))
    Y = np.random.default_rng(1).normal(size=(2, 13))
    before = e.P.copy()
    e.downdate_covariance(Y)
    np.testing.assert_allclose(e.P, before - Y.T @ Y, rtol=0, atol=1e-14)
    assert np.array_equal(e.P, e.P.T)
    with pytest.raises(SlamError, match="owner of its step listener"):
        EkfSlam(SlamConfig(), _Recorder()).set_map(np.zeros((1, 2)), np.eye(2))
