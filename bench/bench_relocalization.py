"""Global relocalization's per-scan cost on a large map (``make bench``, section
``relocalization``).

A :class:`agv_slam.localization.Localizer` with no pose on the 1000-rod loop of the offline
benchmark (``bench_offline.large_world``), fed the scans of a robot standing at a random
place (true (range, bearing) of the rods it sees, with the sensor's noise) until it is
relocalized: CPU per scan (the search runs ``relocalization.VOTES_PER_S`` votes per second of
scan stamps, here 20 Hz),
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
SCAN_PERIOD_S = 0.05  # the scans' stamps 50 ms apart (20 Hz)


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
            loc.observe(z, SCAN_PERIOD_S * scans)
            per_scan_ms.append(1e3 * (time.process_time() - t0))
            scans += 1
        scans_to_decision.append(scans)
        if loc.localized and np.hypot(*(loc.pose()[:2] - pose[:2])) < 0.1:
            correct += 1
    med = float(np.median(per_scan_ms))
    p99 = float(np.percentile(per_scan_ms, 99))
    mx = float(np.max(per_scan_ms))
    per_s = sum(per_scan_ms) / (len(per_scan_ms) * SCAN_PERIOD_S)  # [ms per s of data]
    res = SectionResult("relocalization")
    res.rows.append(Row("relocalization", f"global relocalization at {n} landmarks: CPU per "
                        "scan median / p99 / max", f"{med:.2f} / {p99:.2f} / {mx:.2f} ms",
                        f"<= {TARGET_MS:g} ms (p99)", p99 <= TARGET_MS,
                        f"{trials} standing robots at {1 / SCAN_PERIOD_S:g} Hz, scans to a pose "
                        f"median {int(np.median(scans_to_decision))} (max "
                        f"{max(scans_to_decision)}), {correct}/{trials} at the true pose; "
                        f"{per_s:.0f} ms of CPU per second of scans while searching; map index "
                        f"{1e3 * index_s:.0f} ms once per map; the max is one scan's (the "
                        "machine is shared: the verdict on the 99th percentile)"))
    res.details = {"per_scan_ms": per_scan_ms, "scans_to_decision": scans_to_decision,
                   "correct": correct, "trials": trials, "index_ms": 1e3 * index_s}
    return res


if __name__ == "__main__":
    r = run()
    for row in r.rows:
        print(row.item, "|", row.value, "|", row.target, "|", row.verdict, "|", row.note)
