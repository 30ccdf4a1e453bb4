"""Detector benchmark: time per 361-beam scan of ``detect_spike`` and ``detect_cluster``,
the numpy code and the compiled path side by side.

Design notes: ``docs/design.md`` (bench/bench_detector.py).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from bench.bench_common import Row, SectionResult, fmt_us, percentile_us

#: Issue 25's target for the compiled path: median per 361-beam scan [us].
TARGET_US = 60.0


def simulated_scans(n_poses: int, seed: int = 6) -> tuple[list[np.ndarray], float, float,
                                                          np.ndarray]:
    """(float32 scans, angle_min, angle_increment, robot poses) along the demo loop."""
    from agv_control.trajectories import make_trajectory
    from agv_hw_sim.lidar import LidarConfig, simulate_scan
    from agv_hw_sim.world import default_world
    from agv_msgs_py.robot_description import RobotDescription

    world = default_world()
    cfg, mount = LidarConfig(), RobotDescription().laser_mount_pose
    rng = np.random.default_rng(seed)
    loop = make_trajectory("rounded_rectangle")
    path = loop.sample_path(step_m=loop.path.length_m / n_poses)[:n_poses]
    poses = path + rng.normal(0.0, [0.05, 0.05, np.radians(3.0)], size=path.shape)
    scans = [simulate_scan(world, p, cfg, rng, mount_pose=mount).astype(np.float32) for p in poses]
    return scans, cfg.angle_min_rad, cfg.resolution_rad, poses


def run(quick: bool = False) -> SectionResult:
    from agv_slam import detector_base
    from agv_slam.detector import detect_landmarks
    from agv_slam.detector_base import DetectorConfig

    t_start = time.perf_counter()
    n_poses = 100 if quick else 400
    passes = 2 if quick else 6
    scans, a_min, a_inc, _ = simulated_scans(n_poses)
    base = DetectorConfig()
    # (method, implementation): the numpy reference and the compiled path, same scans
    variants = [(m, impl) for m in ("spike", "cluster") for impl in ("pure", "compiled")]
    cfgs = {m: dataclasses.replace(base, method=m) for m in ("spike", "cluster")}
    samples: dict[tuple[str, str], list[int]] = {v: [] for v in variants}
    cpu: dict[tuple[str, str], list[int]] = {v: [] for v in variants}
    found: dict[tuple[str, str], list[int]] = {v: [] for v in variants}
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    saved = detector_base.IMPLEMENTATION
    try:
        for m, impl in variants:  # warm-up (imports, numpy caches)
            detector_base.IMPLEMENTATION = impl
            for r in scans[:20]:
                detect_landmarks(r, a_min, a_inc, cfgs[m], scan_range_min=0.05,
                                 scan_range_max=8.0)
        for p in range(passes):
            for r in scans:
                for v in variants:
                    m, detector_base.IMPLEMENTATION = v
                    c0, t0 = cpu_clock(), clock()
                    pts = detect_landmarks(r, a_min, a_inc, cfgs[m], scan_range_min=0.05,
                                           scan_range_max=8.0)
                    samples[v].append(clock() - t0)
                    cpu[v].append(cpu_clock() - c0)
                    if p == 0:
                        found[v].append(len(pts))
    finally:
        detector_base.IMPLEMENTATION = saved
    res = SectionResult("detector")
    beams = scans[0].size
    for m, impl in variants:
        v = (m, impl)
        med = percentile_us(samples[v], 50)
        p99 = percentile_us(samples[v], 99)
        compiled = impl == "compiled"
        pure_med = percentile_us(samples[(m, "pure")], 50)
        note = (f"CPU-time median {fmt_us(percentile_us(cpu[v], 50))}; {len(samples[v])} calls, "
                f"{np.mean(found[v]):.1f} landmarks/scan")
        if compiled:
            note += f"; {pure_med / med:.1f}x the numpy code"
        res.rows.append(Row("detector", f"{m} ({impl}): median / p99 per {beams}-beam scan",
                            f"{fmt_us(med)} / {fmt_us(p99)}",
                            f"<= {TARGET_US:.0f} us median" if compiled else "",
                            med <= TARGET_US if compiled else None, note))
        # the default implementation's figures keep their old keys
        key = m if compiled else f"{m}_pure"
        res.details[key] = {"median_us": med, "p99_us": p99, "calls": len(samples[v]),
                            "cpu_median_us": percentile_us(cpu[v], 50),
                            "cpu_p99_us": percentile_us(cpu[v], 99),
                            "mean_landmarks_per_scan": float(np.mean(found[v])),
                            "min_us": percentile_us(samples[v], 0), "implementation": impl}
    res.details["scans"] = {"poses": n_poses, "passes": passes, "beams": beams,
                            "source": "simulate_scan(default_world) along the demo loop"}
    res.wall_s = time.perf_counter() - t_start
    return res


if __name__ == "__main__":
    from bench.bench_common import format_table

    r = run()
    print(format_table(r.rows))
