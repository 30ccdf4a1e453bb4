"""Association and map management under clutter: JCBB + batched update vs the sequential NN.

Synthetic laps with spurious, near-rod and walker clutter; per scene and variant the pose
error, the map and the observe() CPU time. Design notes: ``docs/design.md``
(bench_association.py).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from agv_slam.landmark_evidence import LandmarksConfig
from agv_slam.slam_config import SlamConfig
from agv_slam.slam_pipeline import SlamPipeline
from bench.bench_common import Row, SectionResult
from tests.support import evaluation as ev

#: name -> SlamConfig overrides
VARIANTS: dict[str, dict[str, object]] = {
    "NN sequential, no deletion": {"association.method": "nn", "batch_update": False,
                                   "landmarks": LandmarksConfig().without_evidence()},
    "NN batched + quality": {"association.method": "nn"},
    "JCBB sequential + quality": {"batch_update": False},
    "JCBB batched + quality (default)": {},
}


@dataclass(frozen=True)
class Scene:
    name: str
    spurious_rate: float = 0.0
    near_probability: float = 0.0
    walker: bool = False
    odometry_scale: float = 1.0
    range_sigma_m: float | None = None  # sensor noise of truth and filter (None: default)
    bearing_sigma_rad: float | None = None


SCENES = (
    Scene("clean"),
    Scene("spurious + near", 1.0, 0.15),
    Scene("spurious + near + walker", 1.0, 0.15, True),
    Scene("all, odo x4", 1.0, 0.15, True, 4.0),
    Scene("all, odo x4, sensor 0.1 m / 0.03 rad", 1.0, 0.15, True, 4.0, 0.1, 0.03),
)


def _laser_pose(pose: np.ndarray, cfg: SlamConfig) -> tuple[float, float, float]:
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    mx, my, myaw = cfg.robot.laser_mount_pose
    return (x + c * mx - s * my, y + s * mx + c * my, th + myaw)


def _to_laser(points: np.ndarray, lp: tuple[float, float, float]) -> np.ndarray:
    sx, sy, yaw = lp
    c, s = math.cos(yaw), math.sin(yaw)
    d = points - (sx, sy)
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


def walker_position(t_s: float) -> np.ndarray:
    """The person: along y = 0 from x = −7 to 7 and back at 0.7 m/s."""
    period = 2 * 14.0 / 0.7
    u = (t_s % period) * 0.7
    x = -7.0 + (u if u <= 14.0 else 28.0 - u)
    return np.array([x, 0.0])


def cluttered_lap(scene: Scene, seed: int, cfg: SlamConfig) -> ev.LapData:
    """A synthetic lap with the scene's clutter added to every detection set."""
    rng = np.random.default_rng(seed)
    lap = ev.synthetic_lap(cfg, rng)
    clutter_rng = np.random.default_rng(10_000 + seed)
    t0 = lap.wheel_stamps_ns[0]
    dets = []
    for stamp, det in zip(lap.det_stamps_ns.tolist(), lap.detections, strict=True):
        k = int(np.searchsorted(lap.wheel_stamps_ns, stamp))
        pose = lap.true_poses[min(k, lap.true_poses.shape[0] - 1)]
        lp = _laser_pose(pose, cfg)
        extra = []
        n_sp = clutter_rng.poisson(scene.spurious_rate) if scene.spurious_rate else 0
        if n_sp:
            r = clutter_rng.uniform(0.5, 7.0, n_sp)
            b = clutter_rng.uniform(-0.5 * math.pi, 0.5 * math.pi, n_sp)
            extra.append(np.column_stack([r * np.cos(b), r * np.sin(b)]))
        if scene.near_probability and det.shape[0]:
            pick = clutter_rng.random(det.shape[0]) < scene.near_probability
            if pick.any():
                n = int(pick.sum())
                r = clutter_rng.uniform(0.15, 0.4, n)
                a = clutter_rng.uniform(-math.pi, math.pi, n)
                extra.append(det[pick] + np.column_stack([r * np.cos(a), r * np.sin(a)]))
        if scene.walker:
            p = _to_laser(walker_position(1e-9 * (stamp - t0))[None], lp)[0]
            if math.hypot(*p) <= 8.0 and p[0] > 0.0:
                extra.append((p + clutter_rng.normal(0.0, 0.01, 2))[None])
        dets.append(np.vstack([det, *extra]) if extra else det)
    return replace(lap, detections=dets)


def run_lap(lap: ev.LapData, cfg: SlamConfig) -> dict[str, float]:
    """Feed a lap to a pipeline (as ``evaluation.run_pipeline``), timing each observe."""
    pipe = SlamPipeline(cfg)
    observe = pipe.ekf.observe
    cpu: list[int] = []

    def timed(*a, **k):  # type: ignore[no-untyped-def]
        c0 = time.thread_time_ns()
        r = observe(*a, **k)
        cpu.append(time.thread_time_ns() - c0)
        return r

    pipe.ekf.observe = timed  # type: ignore[method-assign]
    poses = np.full((lap.wheel_stamps_ns.size, 3), np.nan)
    j = 0
    for k, t in enumerate(lap.wheel_stamps_ns.tolist()):
        while j < lap.det_stamps_ns.size and lap.det_stamps_ns[j] <= t:
            pipe.on_landmarks(int(lap.det_stamps_ns[j]), lap.detections[j])
            j += 1
        est = pipe.on_wheel_state(t, float(lap.left[k]), float(lap.right[k]))
        if est is not None:
            poses[k] = est.pose
    e = ev.pose_errors(poses, lap.true_poses)
    err = np.hypot(e[:, 0], e[:, 1])
    lms = pipe.ekf.landmarks()
    dist, idx = ev.match_landmarks(lms, lap.rods)
    on = dist < 0.3
    per_rod = np.bincount(idx[on], minlength=lap.rods.shape[0])
    return {
        "rmse_m": float(np.sqrt(np.nanmean(err ** 2))), "max_m": float(np.nanmax(err)),
        "landmarks": float(lms.shape[0]), "on_rod": float(np.count_nonzero(per_rod)),
        "spurious": float(np.count_nonzero(~on)), "duplicates": float(np.sum(per_rod > 1)),
        "landmark_rmse_m": float(np.sqrt(np.mean(dist[on] ** 2))) if on.any() else math.nan,
        "observe_cpu_us": float(np.median(cpu)) * 1e-3,
        "deleted": float(pipe.stats.landmarks_deleted), "rejected": float(pipe.stats.rejected),
    }


def run(quick: bool = False) -> SectionResult:
    t_start = time.perf_counter()
    res = SectionResult("association")
    seeds = (0,) if quick else (0, 1, 2)
    table: dict[str, dict[str, dict[str, float]]] = {}
    for scene in SCENES:
        base = ev.lap_config()
        cfg0 = replace(base, noise=replace(
            base.noise, wheel_var_per_rad=base.noise.wheel_var_per_rad * scene.odometry_scale ** 2,
            wheel_floor_rad=base.noise.wheel_floor_rad * scene.odometry_scale,
            range_sigma_m=scene.range_sigma_m or base.noise.range_sigma_m,
            bearing_sigma_rad=scene.bearing_sigma_rad or base.noise.bearing_sigma_rad))
        laps = [cluttered_lap(scene, s, cfg0) for s in seeds]
        table[scene.name] = {}
        for name, over in VARIANTS.items():
            cfg = ev.slam_config(over, base=cfg0)
            runs = [run_lap(lap, cfg) for lap in laps]
            agg = {k: float(np.mean([r[k] for r in runs])) for k in runs[0]}
            agg["max_m"] = float(max(r["max_m"] for r in runs))
            table[scene.name][name] = agg
            res.rows.append(Row(
                "association", f"{scene.name}: {name}",
                f"RMSE {100 * agg['rmse_m']:.2f} cm (max {100 * agg['max_m']:.1f})",
                note=f"map {agg['landmarks']:.1f} = {agg['on_rod']:.1f} rods of 16 + "
                f"{agg['spurious']:.1f} spurious, {agg['duplicates']:.1f} dup, lm RMSE "
                f"{100 * agg['landmark_rmse_m']:.2f} cm, deleted {agg['deleted']:.1f}, "
                f"rejected {agg['rejected']:.0f}, observe {agg['observe_cpu_us']:.0f} us CPU "
                f"(mean of {len(seeds)} laps)"))
    res.details["scenes"] = table
    res.details["seeds"] = list(seeds)
    res.wall_s = time.perf_counter() - t_start
    return res


if __name__ == "__main__":
    import sys

    from bench.bench_common import format_table

    r = run(quick="--quick" in sys.argv)
    print(format_table(r.rows))
