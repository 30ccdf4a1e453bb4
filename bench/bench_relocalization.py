"""Global relocalization's per-scan cost on a large map (``make bench``, section
``relocalization``).

A :class:`agv_slam.localization.Localizer` with no pose on the 1000-rod loop of the offline
benchmark (``bench_offline.large_world``), fed the scans of a robot standing at a random
place (true (range, bearing) of the rods it sees, with the sensor's noise) until it is
relocalized: CPU per scan (the search runs ``relocalization.SEEDS_PER_SCAN`` votes a scan),
scans to the decision, and whether the pose found is the true one. The map index (pairs by
distance, a k-d tree) is built once per map: its time is reported beside.
"""

from __future__ import annotations

import math
import time

import numpy as np

from bench.bench_common import Row, SectionResult

TARGET_MS = 5.0  # CPU per scan at 1000 map landmarks (the SLAM-core issue)
N_LANDMARKS = 1000


def run(quick: bool = False) -> SectionResult:
    from agv_slam.association import predicted_visible
    from agv_slam.localization import Localizer
    from agv_slam.map_file import LandmarkMap
    from agv_slam.observation_model import predict_range_bearing
    from bench import bench_offline as bo
    from tests.support.evaluation import slam_config

    world = bo.large_world(N_LANDMARKS, 0)
    L = np.asarray(world.rod_positions, dtype=float)
    n = L.shape[0]
    the_map = LandmarkMap(L, 1e-4 * np.eye(2 * n))
    cfg = slam_config(mode="localization", map__file="bench.yaml", initial_sigma_xy_m=1e3,
                     initial_sigma_yaw_rad=math.pi)  # the start unknown: searched for
    rng = np.random.default_rng(3)
    per_scan_ms: list[float] = []
    scans_to_decision: list[int] = []
    correct = 0
    trials = 3 if quick else 8
    c0 = time.process_time()
    loc = Localizer(cfg, the_map)
    index_s = time.process_time() - c0
    mount = cfg.robot.laser_mount_pose
    for _ in range(trials):
        loc.reset()
        i = int(rng.integers(n))
        pose = np.array([L[i, 0] + rng.uniform(-1.0, 1.0), L[i, 1] + rng.uniform(-1.0, 1.0),
                         rng.uniform(-np.pi, np.pi)])
        zhat = predict_range_bearing(pose, L, mount)[0]
        vis = predicted_visible(zhat, cfg.landmarks.max_range_m, cfg.landmarks.half_fov_rad,
                                cfg.landmarks.occlusion_radius_m)
        scans = 0
        while not loc.localized and scans < 2000:
            z = zhat[vis] + rng.normal(0.0, (cfg.noise.range_sigma_m, cfg.noise.bearing_sigma_rad),
                                       (int(vis.sum()), 2))
            t0 = time.process_time()
            loc.observe(z, 0.05 * scans)
            per_scan_ms.append(1e3 * (time.process_time() - t0))
            scans += 1
        scans_to_decision.append(scans)
        if loc.localized and np.hypot(*(loc.pose()[:2] - pose[:2])) < 0.1:
            correct += 1
    med = float(np.median(per_scan_ms))
    mx = float(np.max(per_scan_ms))
    res = SectionResult("relocalization")
    res.rows.append(Row("relocalization", f"global relocalization at {n} landmarks: CPU per "
                        "scan median / max", f"{med:.2f} / {mx:.2f} ms", f"<= {TARGET_MS:g} ms",
                        mx <= TARGET_MS,
                        f"{trials} standing robots, scans to a pose median "
                        f"{int(np.median(scans_to_decision))} (max {max(scans_to_decision)}), "
                        f"{correct}/{trials} at the true pose; map index {1e3 * index_s:.0f} ms "
                        "once per map"))
    res.details = {"per_scan_ms": per_scan_ms, "scans_to_decision": scans_to_decision,
                   "correct": correct, "trials": trials, "index_ms": 1e3 * index_s}
    return res


if __name__ == "__main__":
    r = run()
    for row in r.rows:
        print(row.item, "|", row.value, "|", row.target, "|", row.verdict, "|", row.note)
