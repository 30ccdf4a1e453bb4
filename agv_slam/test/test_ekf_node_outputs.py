"""ekf_slam's per-message outputs as CDR bytes: the serialization of the messages it built."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from agv_msgs_py.cdr import encode_tf_message
from agv_msgs_py.conversions import make_tf_message, tf_message_available
from agv_slam.ekf_node import (
    landmarks_bytes,
    landmarks_message,
    odometry_bytes,
    odometry_from_estimate,
)
from agv_slam.pipeline_io import estimate_transforms
from agv_slam.slam_pipeline import SlamPipeline
from tests.support import evaluation as ev

MS = 1_000_000  # ns
ROD_LASER = np.array([[3.0, 0.5], [4.0, -1.0], [2.5, 1.75]])


def _same_serialization(data: bytes, msg) -> None:  # type: ignore[no-untyped-def]
    """rclpy's serialization of ``msg`` but for its (uninitialized) padding, zero in ``data``."""
    ref = serialize_message(msg)
    assert len(data) == len(ref)
    assert all(data[i] == 0 for i in range(len(ref)) if data[i] != ref[i])
    assert deserialize_message(data, type(msg)) == msg


def _estimates() -> tuple[SlamPipeline, list]:  # type: ignore[type-arg]
    cfg = ev.slam_config({"landmarks": ev.FIRST_SIGHTING}, timing__detection_latency_s=0.0)
    pipe = SlamPipeline(cfg)
    out = []
    for k in range(12):
        t = 1000 * MS + 20 * MS * k
        if k in (3, 7):
            pipe.on_landmarks(t - 5 * MS, ROD_LASER)
        est = pipe.on_wheel_state(t, 0.1 * k, 0.12 * k, 5.0, 6.0)
        if est is not None:
            out.append(est)
    return pipe, out


@pytest.mark.parametrize("frames", [("map", "base_link"), ("odd", "a"),
                                    ("agv7/a_long_map_frame_name", "agv7/base_link")])
def test_odometry_and_tf_bytes_are_the_old_messages(frames: tuple[str, str]) -> None:
    pipe, ests = _estimates()
    assert len(ests) >= 8 and pipe.ekf.n_landmarks == 3
    for est in ests:
        _same_serialization(odometry_bytes(est, *frames), odometry_from_estimate(est, *frames))
        if tf_message_available():
            tfs = estimate_transforms(est, pipe.config)
            _same_serialization(encode_tf_message(tfs), make_tf_message(tfs))


def test_landmarks_bytes_are_the_old_message() -> None:
    pipe, _ = _estimates()
    _same_serialization(landmarks_bytes(pipe), landmarks_message(pipe))
    _same_serialization(landmarks_bytes(SlamPipeline(pipe.config)),
                        landmarks_message(SlamPipeline(pipe.config)))  # empty map
