"""agv_slam.pose_trail: the newest poses, spaced apart, in order, across buffer compactions."""

from __future__ import annotations

import numpy as np
import pytest

from agv_slam.pose_trail import PoseTrail


def test_the_trail_keeps_the_newest_poses_in_order_across_compactions() -> None:
    trail = PoseTrail(3)
    for k in range(20):  # 20 appends: the 6-slot buffer compacts several times
        assert trail.add(k, [float(k), 0.0, 0.1 * k])
        assert len(trail) == min(k + 1, 3)
        assert trail.stamps_ns.tolist() == list(range(max(0, k - 2), k + 1))
        assert np.allclose(trail.poses[:, 0], trail.stamps_ns)
        assert np.allclose(trail.poses[:, 2], 0.1 * trail.stamps_ns)


def test_a_pose_closer_than_the_spacing_is_not_added() -> None:
    trail = PoseTrail(10)
    assert trail.add(0, [0.0, 0.0, 0.0], min_spacing_m=0.05)  # empty: always added
    assert not trail.add(1, [0.03, 0.04, 1.0], min_spacing_m=0.0501)  # 5 cm away
    assert trail.add(2, [0.03, 0.04, 1.0], min_spacing_m=0.05)
    assert trail.stamps_ns.tolist() == [0, 2]


def test_resize_keeps_the_newest_that_fit_and_clear_empties() -> None:
    trail = PoseTrail(5)
    for k in range(5):
        trail.add(k, [k, k, 0.0])
    trail.resize(2)
    assert trail.max_length == 2 and trail.stamps_ns.tolist() == [3, 4]
    trail.add(5, [5, 5, 0.0])
    assert trail.stamps_ns.tolist() == [4, 5]
    trail.resize(4)
    trail.add(6, [6, 6, 0.0])
    assert trail.stamps_ns.tolist() == [4, 5, 6]
    trail.clear()
    assert len(trail) == 0 and trail.poses.shape == (0, 3)
    with pytest.raises(ValueError, match="max_length"):
        PoseTrail(0)
