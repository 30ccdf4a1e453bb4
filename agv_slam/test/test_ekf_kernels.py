"""The EKF's compiled per-scan kernels (agv_slam/_ekf_c.c, issue 25) against the numpy code
and against the code before them (tests/support/ekf_reference.py): the same inputs give
the same association decisions and the same state and covariance.

The kernels repeat the numpy code operation for operation, so most compare bit for bit;
the innovation covariances (numpy sums them through BLAS) and everything downstream of
the association compare within 1e-9 (the runs here give identical bits as well). Each
test selects the implementations itself (AGV_EKF_IMPL does not matter); the compiled one
needs ``make build``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from agv_slam import association as asm
from agv_slam import observation_model as om
from agv_slam.cekf import AreaConfig, CompressedEkf
from agv_slam.ekf import EkfSlam
from agv_slam.landmark_evidence import EvidenceModel, LandmarksConfig
from bench.bench_ekf import apply_observe, build_scenario
from tests.support import evaluation as ev
from tests.support.ekf_reference import implementation, reference

#: State, covariance and NIS agreement between the paths (absolute).
TOL = 1e-9
MOUNT = (0.45, 0.02, 0.01)  # a laser mount off the axis, slightly turned (x, y [m], yaw [rad])

def _both(fn: Callable[..., Any], *args: Any) -> tuple[Any, Any]:
    """``fn(*args)`` with the numpy kernels, then with the compiled ones."""
    with implementation("pure"):
        pure = fn(*copy.deepcopy(args))
    with implementation("compiled"):
        comp = fn(*copy.deepcopy(args))
    return pure, comp


def _same(a: Any, b: Any) -> bool:
    """Bit-identical arrays (NaN equal to NaN), tuples of them, or equal values."""
    if isinstance(a, tuple):
        return len(a) == len(b) and all(_same(u, v) for u, v in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return (a.dtype == b.dtype and a.shape == b.shape
                and bool(np.array_equal(a, b, equal_nan=a.dtype.kind == "f")))
    return bool(a == b)


def test_kernels_repeat_the_numpy_code_bit_for_bit() -> None:
    rng = np.random.default_rng(25)
    for trial in range(40):
        n = int(rng.integers(0, 120))
        lm = rng.uniform(-25.0, 25.0, (n, 2))
        pose = rng.uniform(-3.0, 3.0, 3)
        sx, sy, _, _, _ = om.laser_in_map(pose, MOUNT)
        if n > 2:
            lm[0] = (sx + 2e-4, sy)  # nearer than MIN_RANGE_M: the Jacobians at the bound
            lm[1] = lm[2]  # two landmarks at one place (occlusion ties)
        zhat, HR, HL = om.predict_range_bearing(pose, lm, MOUNT)
        assert _same(*_both(om.predict_range_bearing, pose, lm, MOUNT)), trial
        z = np.column_stack([rng.uniform(-1.0, 20.0, 12), rng.uniform(-7.0, 7.0, 12)])
        z[3, 0], z[4, 1], z[5, 0], z[6, 1] = math.nan, math.inf, 1e-4, math.pi
        assert _same(*_both(om.valid_detections, z)), trial
        zz = om.valid_detections(z)[0]
        S = rng.uniform(0.01, 1.0, (n, 2, 2))
        S[:, 0, 1] = S[:, 1, 0] = 0.3 * np.sqrt(S[:, 0, 0] * S[:, 1, 1])
        assert _same(*_both(asm.mahalanobis_table, zz, zhat, S)), trial
        d2 = asm.mahalanobis_table(zz, zhat, S)
        d2[0, : n // 2] = 1.0  # ties between candidates of one detection
        for gate in (0.5, 9.21, 1e3):
            assert _same(*_both(asm.compatible_pairs, d2, gate)), (trial, gate)
        for rho in (0.0, 0.05, 0.8):
            for r_min in (0.0, 0.2):
                assert _same(*_both(asm.predicted_visible, zhat, 7.5, 1.48, rho, r_min)), trial


def test_evidence_look_repeats_the_numpy_code() -> None:
    rng = np.random.default_rng(3)
    cfgs = (LandmarksConfig(),
            LandmarksConfig(false_probability=(0.0, 0.01, 0.05, 0.2),
                            clutter_probability=(0.0, 0.3, 0.9, 0.9)),
            LandmarksConfig(look_interval_s=0.0))
    for cfg in cfgs:
        model = EvidenceModel(cfg)
        for _ in range(20):
            n = 50
            lo = rng.uniform(-13.0, 13.0, n)
            lc = rng.uniform(-6.0, 6.0, n)
            last = np.where(rng.random(n) < 0.2, math.nan, rng.uniform(0.0, 10.0, n))
            idx = np.sort(rng.choice(n, 30, replace=False))
            r = rng.uniform(-0.5, 9.0, 30)
            r[:3] = (math.nan, math.inf, 7.5)
            hit = rng.random(30) < 0.5

            def look(lo: np.ndarray, last: np.ndarray, lc: np.ndarray, idx: np.ndarray,
                     r: np.ndarray, hit: np.ndarray, model: EvidenceModel = model
                     ) -> tuple[np.ndarray, ...]:
                model.look(lo, last, idx, r, hit, 10.05, lc)
                return lo, last, lc

            assert _same(*_both(look, lo, last, lc, idx, r, hit))
            rep = np.concatenate((idx, idx[:3]))  # repeated indices: the numpy rules
            assert _same(*_both(look, lo, last, lc, rep, np.concatenate((r, r[:3])),
                                np.concatenate((hit, ~hit[:3]))))


def test_pair_system_and_innovation_covariances() -> None:
    """The stacked model bit for bit (its two products are numpy's in both paths); the
    marginal innovation covariances within 1e-12 relative (the compiled sum's order)."""
    ekf0, scans = build_scenario(100, 6)
    for k, sc in enumerate(scans):
        ekf0.predict(sc.d_phi_r, sc.d_phi_l)  # type: ignore[attr-defined]
        z = om.valid_detections(sc.z)[0]
        zhat, HR, HL = ekf0.predicted_observations()  # type: ignore[attr-defined]
        pure, comp = _both(lambda e, HR, HL: e.innovation_covariances(HR, HL), ekf0, HR, HL)
        assert np.allclose(pure, comp, rtol=1e-12, atol=0.0), k
        lm = np.asarray(sc.ids, dtype=np.intp)
        for pairs in (np.column_stack([np.arange(lm.size), lm]),  # distinct landmarks
                      np.array([[0, lm[0]], [1, lm[0]], [1, lm[1]], [2, lm[-1]]])):
            pairs = pairs.astype(np.intp)
            p, c = _both(lambda e, *a: e.pair_system(*a), ekf0, z, pairs, zhat, HR, HL)
            for name in ("cols", "H", "HP", "nu", "S"):
                assert _same(getattr(p, name), getattr(c, name)), (k, name)
        apply_observe(ekf0, sc, 0.04 * k)


def _record(cls: Any, mp: pytest.MonkeyPatch) -> list[Any]:
    """The reports of every ``cls.observe`` while the patch lasts."""
    reports: list[Any] = []
    observe = cls.observe

    def recording(self: Any, *args: Any, **kwargs: Any) -> Any:
        rep = observe(self, *args, **kwargs)
        reports.append(rep)
        return rep

    mp.setattr(cls, "observe", recording)
    return reports


def _assert_reports_agree(a: list[Any], b: list[Any]) -> None:
    """The same association decisions scan by scan, the NIS within TOL."""
    assert len(a) == len(b)
    for k, (u, v) in enumerate(zip(a, b, strict=True)):
        assert (u.updated, u.initialized, u.tentative, u.ambiguous, u.refused, u.rejected,
                u.deleted, u.merged, u.association) == (
            v.updated, v.initialized, v.tentative, v.ambiguous, v.refused, v.rejected,
            v.deleted, v.merged, v.association), k
        assert np.allclose(u.nis, v.nis, rtol=0.0, atol=TOL), k


def _run_lap(estimator: str, seed: int) -> tuple[list[Any], ev.RunResult, Any, Any]:
    cfg = ev.lap_config(estimator=estimator)
    lap = ev.synthetic_lap(cfg, np.random.default_rng(seed), duration_s=60.0)
    cls = CompressedEkf if estimator == "compressed_ekf" else EkfSlam
    with pytest.MonkeyPatch.context() as mp:
        reports = _record(cls, mp)
        res = ev.run_pipeline(lap, cfg)
    est = res.pipeline.ekf
    return reports, res, np.array(est.x), np.array(est.P)  # type: ignore[attr-defined]


@pytest.mark.parametrize("estimator", ["ekf", "compressed_ekf"])
def test_a_lap_gives_the_reference_estimate(estimator: str) -> None:
    """A synthetic lap through the pipeline: the code before the kernels, the numpy
    kernels and the compiled ones make the same decisions and the same estimate."""
    with reference():
        ref = _run_lap(estimator, 5)
    with implementation("pure"):
        pure = _run_lap(estimator, 5)
    with implementation("compiled"):
        comp = _run_lap(estimator, 5)
    assert sum(len(r.updated) for r in ref[0]) > 100  # the lap matched landmarks
    for other in (pure, comp):
        _assert_reports_agree(ref[0], other[0])
        assert np.allclose(ref[1].poses, other[1].poses, rtol=0.0, atol=TOL, equal_nan=True)
        assert ref[2].shape == other[2].shape
        assert np.allclose(ref[2], other[2], rtol=0.0, atol=TOL)
        assert np.allclose(ref[3], other[3], rtol=0.0, atol=TOL)


@pytest.mark.parametrize("compressed", [False, True])
def test_the_bench_scans_give_the_reference_estimate(compressed: bool) -> None:
    """bench_ekf's scenario at n = 200 (observe with JCBB; the compressed EKF with an area
    and a switch on the way)."""
    ekf0, scans = build_scenario(200, 40)

    def run() -> tuple[list[Any], Any, Any]:
        est: Any = (CompressedEkf.from_filter(ekf0, AreaConfig(9.0, 0.5, 12.0))  # type: ignore[arg-type]
                    if compressed
                    else copy.deepcopy(ekf0))
        reports = [apply_observe(est, sc, 0.04 * k) for k, sc in enumerate(scans)]
        return reports, np.array(est.x), np.array(est.P)

    with reference():
        ref = run()
    with implementation("compiled"):
        comp = run()
    _assert_reports_agree(ref[0], comp[0])
    assert np.allclose(ref[1], comp[1], rtol=0.0, atol=TOL)
    assert np.allclose(ref[2], comp[2], rtol=0.0, atol=TOL)
