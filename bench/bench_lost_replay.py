"""``slam_offline`` while lost: its slowest window of bag time while a global relocalization
runs on a 1000-landmark map (issue 21: never slower than 20× real time per CPU-second).

    python bench/bench_lost_replay.py [--duration-s 300]

Replays the first ``--duration-s`` of the 1-hour 1000-rod bag (``bench_offline``'s, cached in
out/bench/) in localization mode with no start pose (``initial_sigma_xy_m`` 1000, any
heading), twice: on the true map (the bag's rods, 2 cm σ), where the search ends when a pose
is confirmed, and on an unrelated map (1000 points drawn uniformly over the same area), where
it never may, so every scan pays for a search. Per :data:`agv_slam.offline.WINDOW_S` of bag
log time the process CPU is recorded (``OfflineResult.windows``), the smallest of
:data:`REPEATS` replays (the same work each time: the replay is deterministic); the figure is
the slowest window while searching. Part of ``make bench`` (the relocalization section); prints figures.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

if not __package__:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.bench_common import OUT_DIR, Row, SectionResult  # noqa: E402

TARGET_X = 20.0  # x real time per CPU-second, every window while relocalizing (issue 21)
DURATION_S = 300.0  # bag seconds replayed per map
MAP_SIGMA_M = 0.02  # the maps' landmark standard deviation [m]
#: Replays of each case; a window's CPU is the smallest of them (the machine is shared).
REPEATS = 2


def _maps() -> tuple[Path, Path]:
    """The true map of the 1000-rod world and an unrelated one over the same area."""
    import yaml

    from agv_slam.map_file import LandmarkMap, map_to_document
    from bench.bench_offline import LARGE_RODS, large_world

    rods = np.asarray(large_world(LARGE_RODS, seed=0).rods)[:, :2]  # type: ignore[attr-defined]
    rng = np.random.default_rng(7)
    lo, hi = rods.min(axis=0), rods.max(axis=0)
    other = rng.uniform(lo, hi, size=rods.shape)
    paths = []
    for name, pts in (("true", rods), ("unrelated", other)):
        p = OUT_DIR / "lost" / f"map_{name}_{pts.shape[0]}.yaml"
        cov = MAP_SIGMA_M ** 2 * np.eye(2 * pts.shape[0])
        doc = map_to_document(LandmarkMap(pts, cov))
        del doc["covariance"]  # surveyed: independent landmarks (docs/maps.md)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
        paths.append(p)
    return paths[0], paths[1]


def replay_lost(map_file: Path, duration_s: float) -> dict[str, object]:
    """Localization on ``map_file`` from no start pose over the first ``duration_s`` of the
    1000-rod bag; the replay's windows and what the search found."""
    from agv_slam.offline import load_configs, replay
    from bench.bench_offline import LARGE_DURATION_S, LARGE_RODS, PARAMS_FILE, ensure_synthetic_bag

    bag, _ = ensure_synthetic_bag(LARGE_DURATION_S, seed=0, rods=LARGE_RODS)
    slam, det = load_configs(str(PARAMS_FILE))
    slam = dataclasses.replace(slam, mode="localization", initial_sigma_xy_m=1e3,
                               initial_sigma_yaw_rad=math.pi,
                               map=dataclasses.replace(slam.map, file=str(map_file)))
    out = OUT_DIR / "lost" / f"{map_file.stem}.mcap"
    t0 = time.perf_counter()
    runs = [replay(str(bag), str(out), slam, det, "scan", duration_s) for _ in range(REPEATS)]
    # the same work in each run (deterministic): per window the least disturbed CPU time
    res = dataclasses.replace(runs[0], windows=tuple(
        dataclasses.replace(w, cpu_s=min(r.windows[k].cpu_s for r in runs))
        for k, w in enumerate(runs[0].windows)))
    lost = [w for w in res.windows if w.searching and w.bag_s >= 5.0]
    slow = res.slowest_window(searching=True)
    return {"map": map_file.name, "wall_s": time.perf_counter() - t0,
            "x_per_cpu": res.speed_x_real_time_per_cpu,
            "lost_windows": len(lost), "windows": len(res.windows),
            "lost_cpu_s": sum(w.cpu_s for w in lost), "lost_bag_s": sum(w.bag_s for w in lost),
            "slowest_lost_x": None if slow is None else slow.speed_x_real_time_per_cpu,
            "slowest_lost_at_s": None if slow is None else slow.start_s,
            "startup_cpu_s": res.startup_cpu_s,
            "localized_at_s": next((w.start_s for w in res.windows if not w.searching), None),
            "window_x": [round(w.speed_x_real_time_per_cpu, 1) for w in res.windows]}


def run(quick: bool = False, duration_s: float = DURATION_S) -> SectionResult:
    res = SectionResult("lost")
    t0 = time.perf_counter()
    true_map, other_map = _maps()
    span = 60.0 if quick else duration_s
    for label, path in (("true map", true_map), ("unrelated map", other_map)):
        d = replay_lost(path, span)
        res.details[label] = d
        slow = d["slowest_lost_x"]
        lost_x = (float(d["lost_bag_s"]) / float(d["lost_cpu_s"])  # type: ignore[arg-type]
                  if d["lost_windows"] else math.inf)
        res.rows.append(Row(
            "relocalization", f"slam_offline while relocalizing on a 1000-landmark map ({label}, no "
            f"start pose, first {span:.0f} s of the 1000-rod bag): slowest 10 s window while "
            "searching, x real time per CPU-s",
            "no window searching" if slow is None else f"{float(slow):.0f}x",  # type: ignore[arg-type]
            f">= {TARGET_X:.0f}x", None if slow is None else float(slow) >= TARGET_X,  # type: ignore[arg-type]
            f"{d['lost_windows']} of {d['windows']} windows searching ({lost_x:.0f}x over them), "
            f"whole replay {float(d['x_per_cpu']):.0f}x incl. the set-up (map load and index: "
            f"{float(d['startup_cpu_s']):.2f} CPU-s); "  # type: ignore[arg-type]
            + ("never localized" if d["localized_at_s"] is None
               else f"tracking from the window at {float(d['localized_at_s']):.0f} s")))  # type: ignore[arg-type]
    res.wall_s = time.perf_counter() - t0
    return res


def main() -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration-s", type=float, default=DURATION_S)
    args = ap.parse_args()
    r = run(duration_s=args.duration_s)
    for row in r.rows:
        print(f"{row.item}: {row.value} ({row.note})")
    for k, d in r.details.items():
        print(k, "windows x/CPU-s:", d["window_x"])  # type: ignore[index]
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
