"""Detector on scans from the agv_hw_sim LMS model over the default world (paper hall).

Poses along the demo loop (a 12 m x 6 m rounded rectangle, corner radius 1.5 m); each
scan is simulated with the sim's default noise (sigma = 1 cm) and the detections are
matched against the world's rods in the map frame.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agv_control.trajectories import make_trajectory
from agv_hw_sim.lidar import (
    LidarConfig,
    beam_angles,
    detectable_rods,
    sensor_pose_in_map,
    simulate_scan,
)
from agv_hw_sim.world import default_world
from agv_msgs_py.geometry import transform_points
from agv_msgs_py.robot_description import RobotDescription
from agv_slam.detector import detect_landmarks, detect_rods
from agv_slam.detector_base import DetectorConfig

MOUNT = RobotDescription().laser_mount_pose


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
        sensor = sensor_pose_in_map(pose, MOUNT)
        ranges = simulate_scan(world, pose, lidar, rng, mount_pose=MOUNT)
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


def soak_poses(n_loop: int, n_wander: int, seed: int) -> np.ndarray:
    """Robot poses: n_loop along the demo trajectory, n_wander perturbed like the soak.

    The soak AGV wanders up to 0.8 m off the path under CPU load: lateral offsets uniform
    in ±0.8 m and heading errors in ±20° about random path samples.
    """
    path = make_trajectory("rounded_rectangle").sample_path(0.05)
    loop = path[np.linspace(0, len(path) - 1, n_loop).astype(int)]
    rng = np.random.default_rng(seed)
    base = path[rng.integers(0, len(path), n_wander)]
    lateral = rng.uniform(-0.8, 0.8, n_wander)
    wander = base + np.column_stack([-np.sin(base[:, 2]) * lateral,
                                     np.cos(base[:, 2]) * lateral,
                                     np.radians(rng.uniform(-20.0, 20.0, n_wander))])
    return np.vstack([loop, wander])


def test_cluster_reports_no_box_face_or_corner_over_2000_default_world_scans():
    # Issues 4/5/7: the EKF mapped landmarks on the box face x = 8.2 (8 m from the start
    # pose) and along the hall walls, wherever a surface crossed the detector's 8 m cut.
    # Measured with the fix: 0 false detections in 10 000 such scans (also 0 with
    # max_range_m = 20 m, every box corner and face in range); before it ~0.7 per 100.
    world = default_world()
    lidar = LidarConfig()
    cfg = DetectorConfig()
    angles = beam_angles(lidar)
    rods = world.rods[:, :2]
    rng = np.random.default_rng(2024)
    false_pos = n_scans = 0
    seen: dict[int, int] = {}
    found: dict[int, int] = {}
    near_errors = []
    for pose in soak_poses(1000, 1000, seed=5):
        sensor = sensor_pose_in_map(pose, MOUNT)
        ranges = simulate_scan(world, pose, lidar, rng, mount_pose=MOUNT)
        pts = transform_points(sensor, detect_landmarks(
            ranges, float(angles[0]), lidar.resolution_rad, cfg,
            scan_range_min=lidar.min_range_m, scan_range_max=lidar.max_range_m))
        n_scans += 1
        dist = np.hypot(pts[:, None, 0] - rods[None, :, 0], pts[:, None, 1] - rods[None, :, 1])
        nearest = dist.argmin(axis=1) if len(pts) else np.zeros(0, dtype=int)
        d_min = dist.min(axis=1) if len(pts) else np.zeros(0)
        false_pos += int(np.count_nonzero(d_min > 0.3))
        for k in detectable_rods(world, sensor, lidar, cfg.max_range_m):
            if math.hypot(*(rods[k] - sensor[:2])) > 5.0:
                continue
            seen[k] = seen.get(k, 0) + 1
            hit = (nearest == k) & (d_min <= 0.1)
            if hit.any():
                found[k] = found.get(k, 0) + 1
                near_errors.append(float(d_min[hit].min()))
    per_rod = {k: found.get(k, 0) / n for k, n in seen.items() if n >= 20}
    print(f"\n{n_scans} scans: {false_pos} false detections; recall at <= 5 m per rod "
          f"min {min(per_rod.values()):.3f} over {len(per_rod)} rods; centre error median "
          f"{np.median(near_errors) * 100:.2f} cm")
    assert n_scans == 2000
    assert false_pos <= 1  # <= 1 in 2000 scans
    assert len(per_rod) >= 12  # most of the 16 rods come within 5 m
    assert min(per_rod.values()) >= 0.95
    assert np.median(near_errors) <= 0.01


# --- the hard world: clutter that is not a 5 cm rod ------------------------------------------
HARD_LIDAR = LidarConfig(resolution_rad=math.radians(1.0), range_sigma_m=0.02,
                         dropout_probability=0.01, nan_probability=0.005)


def _clutter_of(p: np.ndarray, world, time_s: float) -> str | None:
    """The clutter object within 30 cm of p (map frame): 'post k', 'person', 'box'; None if
    none (or on a rod)."""
    if np.hypot(*(world.rod_positions - p).T).min() <= 0.1:
        return None
    best, name = 0.3, None
    for k, (x, y, d) in enumerate(world.posts):
        if math.hypot(p[0] - x, p[1] - y) - 0.5 * d <= best:
            best, name = math.hypot(p[0] - x, p[1] - y) - 0.5 * d, f"post {k}"
    for x, y, d in world.walkers[0].legs_at(time_s):
        if math.hypot(p[0] - x, p[1] - y) - 0.5 * d <= best:
            best, name = math.hypot(p[0] - x, p[1] - y) - 0.5 * d, "person"
    x1, y1, x2, y2 = world.segments[-4:].T  # the fifth box
    e = np.column_stack([x2 - x1, y2 - y1])
    u = np.clip(((p - np.column_stack([x1, y1])) * e).sum(1) / (e * e).sum(1), 0.0, 1.0)
    if np.hypot(x1 + u * e[:, 0] - p[0], y1 + u * e[:, 1] - p[1]).min() <= best:
        name = "box"
    return name


@pytest.mark.parametrize("lidar", [LidarConfig(), HARD_LIDAR], ids=["0.5deg-1cm", "1deg-2cm"])
def test_hard_world_rods_found_clutter_rejected_or_bounded(lidar):
    """One lap of the demo loop through worlds/hard_world.yaml, the person walking.

    Recall of the rods stays >= 0.97; the 20 and 30 cm posts and the box pass as rods in
    at most 5 of 100 scans (at 0.5 deg: never); what does pass (12 cm legs, the 10 cm
    post, the person seen from afar by one or two beams) is told apart by its diameter
    bounds over the lap: for every clutter object seen 20 times or more, some sighting's
    D_min exceeds the rod's 5 cm + tolerance (measured: >= 9 cm for all of them).
    """
    from agv_hw_sim.world import builtin_world_path, load_world

    world = load_world(builtin_world_path("hard_world"))
    cfg = DetectorConfig(range_sigma_m=lidar.range_sigma_m)
    loose = DetectorConfig(range_sigma_m=lidar.range_sigma_m, diameter_tolerance_m=1.0)
    angles = beam_angles(lidar)
    path = make_trajectory("rounded_rectangle").sample_path(0.1)
    rng = np.random.default_rng(17)
    tp = n_true = wide_fp = 0
    max_lo: dict[str, float] = {}
    seen: dict[str, int] = {}
    for k, pose in enumerate(path):
        t = 0.2 * k  # 0.1 m of path at 0.5 m/s
        sensor = sensor_pose_in_map(pose, MOUNT)
        r = simulate_scan(world, pose, lidar, rng, t, mount_pose=MOUNT).astype(np.float32)
        every = detect_rods(r, float(angles[0]), lidar.resolution_rad, loose,
                            scan_range_min=lidar.min_range_m, scan_range_max=lidar.max_range_m)
        kept = _is_rod_like(every, cfg)
        pts = transform_points(sensor, every.points)
        visible = set(detectable_rods(world, sensor, lidar, cfg.max_range_m, t))
        n_true += len(visible)
        used: set[int] = set()
        for p, lo, ok in zip(pts, every.diameter_min_m, kept, strict=True):
            d = np.hypot(*(world.rod_positions - p).T)
            if ok and d.min() <= 0.1 and int(d.argmin()) in visible:
                used.add(int(d.argmin()))
            name = _clutter_of(p, world, t)
            if name is None:
                continue
            seen[name] = seen.get(name, 0) + 1
            max_lo[name] = max(max_lo.get(name, 0.0), float(lo))
            wide = name == "box" or (name.startswith("post")
                                     and world.posts[int(name.split()[1]), 2] >= 0.2)
            wide_fp += bool(ok and wide)
        tp += len(used)
    print(f"\n{len(path)} scans: recall {tp / n_true:.3f}, wide clutter passed {wide_fp}, "
          f"max D_min per object [cm]: "
          + ", ".join(f"{k} {v * 100:.1f}" for k, v in sorted(max_lo.items())))
    assert tp / n_true >= 0.97
    assert wide_fp <= (0 if lidar.resolution_rad < math.radians(0.75) else 0.05 * len(path))
    limit = cfg.rod_diameter_m + cfg.diameter_tolerance_m
    often = [k for k, n in seen.items() if n >= 20]
    assert len(often) >= 10  # legs, posts, the person, the box
    assert all(max_lo[k] > limit for k in often), {k: max_lo[k] for k in often}


def _is_rod_like(rods, cfg: DetectorConfig) -> np.ndarray:
    """The diameter test of the detector, applied to loosely detected candidates."""
    tol = cfg.diameter_tolerance_m
    return ((rods.diameter_min_m <= cfg.rod_diameter_m + tol)
            & (rods.diameter_max_m >= cfg.rod_diameter_m - tol))
