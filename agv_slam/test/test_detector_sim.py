"""Detector on scans from the agv_hw_sim LMS model over the default world (paper hall).

Poses along the demo loop (a 12 m x 6 m rounded rectangle, corner radius 1.5 m); each
scan is simulated with the sim's default noise (sigma = 1 cm) and the detections are
matched against the world's rods in the map frame.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agv_hw_sim.lidar import (
    LidarConfig,
    beam_angles,
    raycast,
    raycast_circles,
    sensor_pose_in_map,
    simulate_scan,
)
from agv_hw_sim.world import default_world
from agv_msgs_py.geometry import transform_points
from agv_slam.detector import DetectorConfig, detect_landmarks


def loop_poses(n: int) -> np.ndarray:
    """n poses (x, y, yaw) evenly spaced along the demo loop, counter-clockwise."""
    half_x, half_y, rad = 6.0, 3.0, 1.5
    sx, sy = 2 * (half_x - rad), 2 * (half_y - rad)
    arc = 0.5 * math.pi * rad
    length = 2 * sx + 2 * sy + 4 * arc
    out = []
    for s in np.arange(n) * length / n:
        # legs: bottom straight, arc, right straight, arc, top, arc, left, arc
        for leg in range(8):
            seg = sx if leg in (0, 4) else sy if leg in (2, 6) else arc
            if s <= seg:
                break
            s -= seg
        heading = leg // 2 * 0.5 * math.pi  # 0, pi/2, pi, 3pi/2 on the straights
        corners = [(half_x - rad, -half_y + rad), (half_x - rad, half_y - rad),
                   (-half_x + rad, half_y - rad), (-half_x + rad, -half_y + rad)]
        if leg % 2 == 0:
            start = [(-half_x + rad, -half_y), (half_x, -half_y + rad), (half_x - rad, half_y),
                     (-half_x, half_y - rad)][leg // 2]
            out.append((start[0] + s * math.cos(heading), start[1] + s * math.sin(heading),
                        heading))
        else:
            cx, cy = corners[leg // 2]
            a = heading - 0.5 * math.pi + s / rad
            out.append((cx + rad * math.cos(a), cy + rad * math.sin(a), heading + s / rad))
    return np.array(out)


def detectable_rods(world, sensor_pose, cfg: LidarConfig, max_range: float) -> list[int]:
    """Rods hit by a beam within max_range, inside the field of view, with 0.5 m clear
    behind the beams next to them (noise-free ray cast)."""
    angles = beam_angles(cfg)
    full = raycast(world, sensor_pose, angles, cfg.max_range_m)
    yaw = sensor_pose[2] + angles
    dirs = np.column_stack([np.cos(yaw), np.sin(yaw)])
    out = []
    for k, rod in enumerate(world.rods):
        own = raycast_circles(np.asarray(sensor_pose[:2]), dirs, rod[None, :])
        hits = np.flatnonzero(np.isfinite(own) & (own == full) & (full <= max_range))
        if hits.size == 0 or hits[0] < 2 or hits[-1] > angles.size - 3:
            continue
        front = full[hits].max()
        if full[hits[0] - 1] > front + 0.5 and full[hits[-1] + 1] > front + 0.5:
            out.append(k)
    return out


@pytest.mark.parametrize("method", ["cluster", "spike"])
def test_precision_recall_and_centre_error_on_the_default_world(method):
    world = default_world()
    lidar = LidarConfig()
    det_cfg = DetectorConfig(method=method)
    rng = np.random.default_rng(7)
    angles = beam_angles(lidar)
    tp = fp = n_true = 0
    errors = []
    for pose in loop_poses(40):
        sensor = sensor_pose_in_map(pose, lidar)
        ranges = simulate_scan(world, pose, lidar, rng)
        pts = detect_landmarks(ranges, float(angles[0]), lidar.resolution_rad, det_cfg,
                               scan_range_min=lidar.min_range_m,
                               scan_range_max=lidar.max_range_m)
        pts = transform_points(sensor, pts)
        visible = detectable_rods(world, sensor, lidar, det_cfg.max_range_m)
        rods = world.rods[:, :2]
        used = set()
        for p in pts:
            d = np.hypot(*(rods - p).T)
            k = int(np.argmin(d))
            if d[k] > 0.1:
                fp += 1  # nothing near it: a false landmark
            elif k in visible and k not in used:
                used.add(k)
                errors.append(d[k])
            # a rod that is there but not "detectable" (partly hidden): neither
        tp += len(used)
        n_true += len(visible)
    errors = np.array(errors)
    precision, recall = tp / max(tp + fp, 1), tp / n_true
    print(f"\n{method} on the default world: {n_true} visible rods, P={precision:.3f} "
          f"R={recall:.3f}, centre error mean {errors.mean() * 100:.2f} cm, "
          f"median {np.median(errors) * 100:.2f} cm, p95 {np.percentile(errors, 95) * 100:.2f} cm")
    assert n_true >= 100  # at least 3 rods per pose (the world's design rule)
    assert recall >= 0.95
    assert np.median(errors) <= 0.01
    assert np.percentile(errors, 95) <= 0.03
    if method == "cluster":
        assert precision >= 0.99
    else:
        assert precision >= 0.5  # the paper's rule also fires at box corners and wall ends
