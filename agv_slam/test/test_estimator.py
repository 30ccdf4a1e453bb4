"""The estimator interface (agv_slam/estimator.py): every back end implements it, the
configuration picks one, the pipeline never asks for a type, and the EKF and the localizer
make the same update from the same association."""

from __future__ import annotations

import ast
import inspect
import math
from pathlib import Path

import numpy as np
import pytest

from agv_slam.cekf import CompressedEkf
from agv_slam.ekf import EkfSlam, SlamError
from agv_slam.estimator import Estimator, make_estimator
from agv_slam.localization import Localizer
from agv_slam.map_file import LandmarkMap
from agv_slam.observation_model import predict_range_bearing
from agv_slam.slam_config import SlamConfig
from agv_slam.smoother import SmootherSlam
from tests.support import evaluation as ev

PKG = Path(__file__).resolve().parents[1] / "agv_slam"
LANDMARKS = np.array([[3.0, 1.0], [4.0, -2.0], [6.0, 0.5], [2.5, -1.0]])
SIGMA_LM_M = 0.02  # map landmarks' standard deviation [m]


def _map() -> LandmarkMap:
    n = LANDMARKS.shape[0]
    return LandmarkMap(LANDMARKS.copy(), SIGMA_LM_M ** 2 * np.eye(2 * n))


def _members(cls: type) -> dict[str, inspect.Signature | None]:
    """Public members of a class (or Protocol) → their signature (None: a property)."""
    out: dict[str, inspect.Signature | None] = {}
    for name, value in inspect.getmembers(cls):
        if name.startswith("_"):
            continue
        if isinstance(value, property):
            out[name] = None
        elif callable(value):
            out[name] = inspect.signature(value)
    return out


BACK_ENDS = {"EkfSlam": lambda: EkfSlam(SlamConfig()),
             "SmootherSlam": lambda: SmootherSlam(SlamConfig(estimator="smoother")),
             "CompressedEkf": lambda: CompressedEkf(SlamConfig()),
             "Localizer": lambda: Localizer(SlamConfig(), _map())}


@pytest.mark.parametrize("name", list(BACK_ENDS))
def test_every_back_end_has_each_member_of_the_interface_with_its_parameters(name: str) -> None:
    est = BACK_ENDS[name]()
    want = _members(Estimator)
    have = _members(type(est))
    assert len(want) >= 20
    for member, sig in want.items():
        if sig is None:  # a property of the interface: a property or an attribute here
            assert hasattr(est, member), f"{name} lacks {member}"
            continue
        got = have.get(member)
        assert got is not None, f"{name}.{member}: not a method"
        assert list(got.parameters) == list(sig.parameters), (name, member)


def test_the_configuration_picks_the_back_end() -> None:
    assert type(make_estimator(SlamConfig(), None)) is EkfSlam
    assert type(make_estimator(SlamConfig(estimator="compressed_ekf"), None)) is CompressedEkf
    loc = make_estimator(ev.slam_config(mode="localization", map__file="m.yaml"), _map())
    assert type(loc) is Localizer and not loc.estimates_map
    with pytest.raises(SlamError, match="without a map"):
        make_estimator(ev.slam_config(mode="localization", map__file="m.yaml"), None)


def test_the_pipeline_node_and_replay_never_test_an_estimator_type() -> None:
    names = {"EkfSlam", "CompressedEkf", "Localizer", "CekfAccumulators"}
    for module in ("slam_pipeline.py", "ekf_node.py", "offline.py"):
        tree = ast.parse((PKG / module).read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "isinstance":
                used = {n.id for n in ast.walk(node.args[1]) if isinstance(n, ast.Name)}
                assert not used & names, f"{module}:{node.lineno} isinstance on {used & names}"


def test_a_slam_filter_refuses_an_initial_pose_and_a_localizer_takes_it() -> None:
    ekf = EkfSlam(SlamConfig())
    assert ekf.set_pose([1.0, 2.0, 0.0], np.eye(3)) is False
    assert np.array_equal(ekf.pose(), [0.0, 0.0, 0.0])
    loc = Localizer(SlamConfig(), _map())
    assert loc.set_pose([1.0, 2.0, 0.3], 1e-4 * np.eye(3)) is True
    assert np.allclose(loc.pose(), [1.0, 2.0, 0.3]) and loc.localized


def test_a_start_pose_too_wide_for_the_map_is_the_prior_of_a_search() -> None:
    """The map's closest landmarks are 1.80 m apart ((4, −2), (2.5, −1)): a start is tracked
    from while √gate · (σ_xy + r_max σ_θ) < 0.90 m, i.e. σ_xy + 7.5 m · σ_θ < 0.297 m at the
    99 % gate (√9.21 = 3.035); wider, it is the prior of a global relocalization."""
    loc = Localizer(SlamConfig(), _map())
    half = 0.5 * math.hypot(1.5, 1.0) / math.sqrt(9.21034037197618)  # 0.2971 m
    assert loc.trackable(np.diag([(half - 1e-3) ** 2, 0.0, 0.0]))
    assert not loc.trackable(np.diag([(half + 1e-3) ** 2, 0.0, 0.0]))
    assert loc.trackable(np.diag([0.0, 0.0, ((half - 1e-3) / 7.5) ** 2]))
    assert not loc.trackable(np.diag([0.1 ** 2, 0.1 ** 2, (0.2 / 7.5) ** 2]))  # 0.1 + 0.2 m
    cov = np.diag([0.5 ** 2, 0.5 ** 2, 0.1 ** 2])
    assert loc.set_pose([1.0, 2.0, 0.3], cov) is True and not loc.localized
    prior = loc.relocalization_prior()
    assert prior is not None
    assert np.allclose(prior[0], [1.0, 2.0, 0.3]) and np.allclose(prior[1], cov)
    loc.relocalize()
    assert loc.relocalization_prior() is None and not loc.localized
    # the configured start alike: σ 1 km is anywhere (the prior still bounds nothing)
    wide = Localizer(SlamConfig(initial_sigma_xy_m=1e3, initial_sigma_yaw_rad=math.pi), _map())
    assert not wide.localized and wide.relocalization_prior() is not None


def test_map_snapshots_carry_the_landmarks_their_covariance_and_the_pose() -> None:
    ekf = EkfSlam(SlamConfig())
    ekf.load_map(_map())
    snap = ekf.map_snapshot(42, np.array([0.1, 0.2, 0.3]))
    assert np.array_equal(snap.landmarks, LANDMARKS) and snap.stamp_ns == 42
    assert np.allclose(snap.covariance, _map().covariance)
    assert np.array_equal(snap.robot_pose, [0.1, 0.2, 0.3])
    loc = Localizer(SlamConfig(), _map())
    assert np.array_equal(loc.map_snapshot(7, None).landmarks, LANDMARKS)


@pytest.mark.parametrize("method", ["jcbb", "nn"])
def test_the_ekf_and_the_localizer_make_the_same_update_from_the_same_association(
        method: str) -> None:
    """A map uncorrelated with the robot: the EKF's joint update over [robot, landmarks],
    marginalized to the robot, is the localizer's update with the landmark covariance in
    the innovation covariance (linear-Gaussian marginalization): same pairs, same pose,
    same covariance."""
    cfg = ev.slam_config(association__method=method, map__landmark_covariance=True,
                     landmarks=ev.NEVER_MAPPED)  # no new landmark in the EKF either
    pose0 = np.array([0.2, -0.1, 0.05])
    P0 = np.diag([0.03 ** 2, 0.03 ** 2, 0.01 ** 2])
    ekf = EkfSlam(cfg)
    ekf.load_map(_map())
    ekf.reset(pose0, P0)
    ekf.load_map(_map())
    loc = Localizer(cfg, _map())
    loc.set_pose(pose0, P0)
    true_pose = pose0 + [0.02, -0.015, 0.008]
    z = predict_range_bearing(true_pose, LANDMARKS[:3], cfg.robot.laser_mount_pose)[0]
    z += [[0.01, -0.004], [-0.008, 0.003], [0.005, 0.002]]
    r_ekf, r_loc = ekf.observe(z, 1.0), loc.observe(z, 1.0)
    assert sorted(r_ekf.updated) == sorted(r_loc.updated) == [0, 1, 2]
    assert np.allclose(ekf.pose(), loc.pose(), atol=1e-10)
    assert np.allclose(ekf.pose_covariance(), loc.pose_covariance(), atol=1e-12)
    assert np.allclose(sorted(r_ekf.nis), sorted(r_loc.nis), atol=1e-9)
    # and the update moved both towards the truth
    assert np.linalg.norm(loc.pose()[:2] - true_pose[:2]) < np.linalg.norm(pose0[:2]
                                                                           - true_pose[:2])
