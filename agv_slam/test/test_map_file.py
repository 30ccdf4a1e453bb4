"""Map files: exact round trip, readable landmarks, validation errors naming the field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from agv_slam.map_file import (
    FORMAT_NAME,
    LandmarkMap,
    MapFileError,
    load_map,
    map_parameters,
    parameter_differences,
    save_map,
)
from agv_slam.slam_config import SlamConfig
from agv_slam.slam_pipeline import SlamPipeline
from tests.support import evaluation as ev


def _map(n: int = 3, seed: int = 0) -> LandmarkMap:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(2 * n, 2 * n)) * 1e-3
    return LandmarkMap(rng.uniform(-5, 5, (n, 2)), A @ A.T + 1e-6 * np.eye(2 * n), "map",
                       123_456_789, {"range_sigma_m": 0.015, "robot.laser_frame": "laser"},
                       np.array([1.0, -2.0, 0.5]))


def test_round_trip_is_exact_and_the_landmarks_are_readable(tmp_path: Path) -> None:
    m = _map(4)
    path = save_map(m, tmp_path / "hall.yaml")
    back = load_map(path)
    assert np.array_equal(back.landmarks, m.landmarks)
    assert np.array_equal(back.covariance, m.covariance)  # the bits: base64 float64
    assert back.stamp_ns == m.stamp_ns and back.frame_id == "map"
    assert back.parameters == m.parameters
    assert np.array_equal(back.robot_pose, m.robot_pose)
    doc = yaml.safe_load(path.read_text())
    assert doc["format"] == FORMAT_NAME and doc["version"] == 1
    assert doc["landmarks"][2]["x_m"] == m.landmarks[2, 0]
    assert doc["landmarks"][2]["covariance_m2"] == m.covariance[4:6, 4:6].tolist()
    assert doc["covariance"]["shape"] == [8, 8]


def test_a_hand_written_map_without_the_block_has_independent_landmarks(tmp_path: Path) -> None:
    p = tmp_path / "surveyed.yaml"
    p.write_text(f"format: {FORMAT_NAME}\nversion: 1\nlandmarks:\n"
                 "  - {x_m: 1.0, y_m: 2.0, covariance_m2: [[1.0e-4, 0.0], [0.0, 4.0e-4]]}\n"
                 "  - {x_m: -3.0, y_m: 0.5, covariance_m2: [[2.0e-4, 1.0e-5], [1.0e-5, 2.0e-4]]}\n")
    m = load_map(p)
    assert m.n_landmarks == 2 and m.frame_id == "map"
    assert np.array_equal(m.covariance, [[1e-4, 0, 0, 0], [0, 4e-4, 0, 0],
                                         [0, 0, 2e-4, 1e-5], [0, 0, 1e-5, 2e-4]])
    assert np.array_equal(m.marginals()[1], [[2e-4, 1e-5], [1e-5, 2e-4]])


def _edit(tmp_path: Path, change) -> Path:  # type: ignore[no-untyped-def]
    path = save_map(_map(3), tmp_path / "m.yaml")
    doc = yaml.safe_load(path.read_text())
    change(doc)
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize(("change", "field"), [
    (lambda d: d.update(version=2), "version"),
    (lambda d: d.update(format="nav2_map"), "format"),
    (lambda d: d.update(colour="red"), "colour"),
    (lambda d: d["landmarks"][1].update(x_m=float("nan")), "landmarks[1].x_m"),
    (lambda d: d["landmarks"][1].update(y_m="north"), "landmarks[1].y_m"),
    (lambda d: d["landmarks"][0].update(covariance_m2=[[1.0, 0.0]]), "landmarks[0].covariance_m2"),
    (lambda d: d["landmarks"][2]["covariance_m2"][0].__setitem__(0, 1.0),
     "landmarks[2].covariance_m2"),  # stale block
    (lambda d: d["landmarks"].pop(), "covariance.shape"),
    (lambda d: d["covariance"].update(data="@@@"), "covariance.data"),
    (lambda d: d.update(frame_id=""), "frame_id"),
    (lambda d: d["robot_pose"].update(yaw_rad=None), "robot_pose.yaw_rad"),
])
def test_validation_names_the_field(tmp_path: Path, change, field: str) -> None:  # type: ignore[no-untyped-def]
    path = _edit(tmp_path, change)
    with pytest.raises(MapFileError) as exc:
        load_map(path)
    assert exc.value.field == field
    assert str(path) in str(exc.value) and isinstance(exc.value, ValueError)


def test_covariance_must_be_positive_semidefinite_and_marginals_positive_definite() -> None:
    with pytest.raises(MapFileError, match="positive semi-definite") as exc:
        LandmarkMap([[0, 0], [1, 0]], np.diag([1.0, 1.0, 1.0, 1.0]) + np.array(
            [[0, 0, 2, 0], [0, 0, 0, 0], [2, 0, 0, 0], [0, 0, 0, 0]]))
    assert exc.value.field == "covariance"
    with pytest.raises(MapFileError) as exc:
        LandmarkMap([[0, 0]], np.diag([1.0, 0.0]))
    assert exc.value.field == "landmarks[0].covariance_m2"


def test_missing_or_garbage_file(tmp_path: Path) -> None:
    with pytest.raises(MapFileError) as exc:
        load_map(tmp_path / "none.yaml")
    assert exc.value.field == "<file>"
    (tmp_path / "g.yaml").write_text("{{{: [")
    with pytest.raises(MapFileError) as exc:
        load_map(tmp_path / "g.yaml")
    assert exc.value.field == "<document>"


def test_parameter_differences() -> None:
    cfg = SlamConfig()
    m = LandmarkMap(np.zeros((0, 2)), np.zeros((0, 0)), parameters=map_parameters(cfg))
    assert parameter_differences(m, map_parameters(cfg)) == []
    other = map_parameters(ev.slam_config(noise__range_sigma_m=0.02))
    assert parameter_differences(m, other) == ["range_sigma_m: map 0.015 != current 0.02"]


def test_a_mapped_lap_saved_and_loaded_restarts_mapping_with_the_same_filter_block(
        tmp_path: Path) -> None:
    cfg = ev.lap_config()
    lap = ev.synthetic_lap(cfg, np.random.default_rng(3), duration_s=30.0)
    pipe = ev.run_pipeline(lap, cfg).pipeline
    n = pipe.ekf.n_landmarks
    assert n >= 8
    saved = pipe.current_map()
    path = save_map(saved, tmp_path / "lap.yaml")
    restarted = SlamPipeline(ev.lap_config(map__file=str(path)))
    assert restarted.ekf.n_landmarks == n
    assert np.array_equal(restarted.ekf.landmarks(), pipe.ekf.landmarks())
    assert np.array_equal(restarted.ekf.P[3:, 3:], pipe.ekf.P[3:, 3:])
    assert np.array_equal(restarted.ekf.P[:3, 3:], np.zeros((3, 2 * n)))  # robot: fresh
    assert np.allclose(restarted.ekf.pose(), [cfg.initial_x_m, cfg.initial_y_m,
                                              cfg.initial_yaw_rad])
    restarted.reset("test")  # a reset goes back to the loaded map, not to an empty one
    assert restarted.ekf.n_landmarks == n
