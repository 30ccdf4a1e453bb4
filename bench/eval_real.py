"""``make eval-real``: slam_offline on the five robots of UTIAS MRCLAM Dataset 1, one table.

    python bench/eval_real.py [--robots 1 2 3 4 5] [--params-file agv_slam/config/mrclam.yaml]
        [--dataset data/mrclam/MRCLAM_Dataset1] [--out out/eval-real] [--duration-s D]
        [--figure docs/mrclam_robot1.png] [--windows 0,250,500 --window-duration-s 1000]

Per robot: ``mrclam_to_mcap`` (barcodes dropped) → ``slam_offline --landmarks bag`` with
the params file → ATE (RMS position error after an SE(2) Umeyama alignment of the
/slam/odom path onto /ground_truth, as ``evo_ape --align``), the same for dead reckoning
(the (v, ω) integrated exactly), map landmarks vs the 15 true ones, landmark RMSE after
the trajectory's alignment (each true landmark to its nearest map landmark), spurious
map landmarks (none of the true ones within 0.5 m) and bag seconds per CPU-second of the
replay. Prints the table with a median row, the targets and met/missed per column;
``--figure`` draws the first robot's paths and map against the truth. ``--windows``
also runs every robot from each of those start times for ``--window-duration-s`` (one run
per robot is one sample of a filter that can commit to a wrong pairing early or late) and
adds the distribution over those runs: ATE median / p75 / max, spurious and map size. Writes
``OUT/results.json``; exit 0 (a missed target is a result), 1 if a robot
could not be evaluated.
"""

from __future__ import annotations

import os

for _k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")  # one core per process, as the nodes (bench/run_all.py)

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

if not __package__:  # `python bench/eval_real.py`: the repo root makes `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import replay  # noqa: E402
from bringup import metrics as mt  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = REPO_ROOT / "out" / "eval-real"
DEFAULT_PARAMS = REPO_ROOT / "agv_slam" / "config" / "mrclam.yaml"
DEFAULT_DATASET = REPO_ROOT / "data" / "mrclam" / "MRCLAM_Dataset1"
#: A map landmark farther than this from every true landmark is spurious [m].
SPURIOUS_GATE_M = 0.5
TRUE_LANDMARKS = 15

#: Issue 10's targets for MRCLAM Dataset 1 (five robots, unknown association).
TARGETS = {
    "ate_median_m": 0.25,
    "ate_max_m": 0.4,
    "landmarks_max": 18,
    "landmark_rmse_m": 0.2,
    "x_real_time_per_cpu_s": 100.0,
}


@dataclass
class RobotResult:
    """The figures of one robot."""

    robot: int
    duration_s: float
    ate_m: float  # SLAM, SE(2)-aligned RMS position error
    ate_dead_reckoning_m: float
    landmarks: int  # in the final map
    landmarks_near_truth: int  # true landmarks with a map landmark within the gate
    landmark_rmse_m: float  # true landmarks to their nearest map landmark, aligned
    spurious: int  # map landmarks with no true landmark within the gate
    x_real_time_per_cpu_s: float  # replay: bag seconds per CPU second
    x_real_time: float  # replay: bag seconds per wall second
    convert_cpu_s: float
    detection_sets: int
    detections: int
    observations_updated: int
    ambiguous: int
    alignment_yaw_rad: float
    alignment_translation_m: tuple[float, float]
    #: times the mapping filter was declared lost (match starvation) and relocalized on its
    #: own map: no robot of the dataset is kidnapped, so each one is a false "lost"
    lost: int = 0


def read_odometry(path: Path, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """Stamps [s] and (N, 3) poses of an Odometry topic; the last message of each stamp
    (bench.replay.read_odometry without the covariances)."""
    t, poses, _ = replay.read_odometry(path, topic)
    return t, poses


#: (N, 2) points of the last PoseArray on a topic (one reader for every scored replay).
read_last_points = replay.read_last_points


def evaluate_robot(robot: int, dataset: Path, params_file: Path, out_dir: Path,
                   start_s: float = 0.0, duration_s: float | None = None) -> RobotResult:
    """Convert one robot, run slam_offline on it and compare with the Vicon truth."""
    from agv_msgs_py.conventions import TOPIC_GROUND_TRUTH, TOPIC_SLAM_LANDMARKS, TOPIC_SLAM_ODOM
    from agv_slam.mrclam import dead_reckoning
    from agv_slam.mrclam_convert import TOPIC_LANDMARKS_TRUTH, bag_config, convert
    from agv_slam.offline import load_configs, replay

    out_dir.mkdir(parents=True, exist_ok=True)
    bag = out_dir / f"robot{robot}.mcap"
    slam_bag = out_dir / f"robot{robot}_slam.mcap"
    c0 = time.process_time()
    rec, counts = convert(dataset, robot, bag, bag_config(params_file), start_s, duration_s)
    convert_cpu = time.process_time() - c0
    slam_cfg, det_cfg = load_configs(str(params_file))
    res = replay(str(bag), str(slam_bag), slam_cfg, det_cfg, landmarks="bag")

    t_gt, gt = read_odometry(bag, TOPIC_GROUND_TRUTH)
    true_lm = read_last_points(bag, TOPIC_LANDMARKS_TRUTH)
    t_est, est = read_odometry(slam_bag, TOPIC_SLAM_ODOM)
    slam_map = read_last_points(slam_bag, TOPIC_SLAM_LANDMARKS)
    ate = mt.aligned_trajectory_error(t_est, est, t_gt, gt)
    dr = dead_reckoning(rec.odom_stamps_ns, rec.v_m_s, rec.w_rad_s)
    ate_dr = mt.aligned_trajectory_error(rec.odom_stamps_ns * 1e-9, dr, t_gt, gt)
    lm = mt.nearest_landmark_errors(ate.alignment.apply(slam_map), true_lm, SPURIOUS_GATE_M)
    s = res.stats
    return RobotResult(
        robot=robot, duration_s=rec.duration_s, ate_m=ate.ate_m, ate_dead_reckoning_m=ate_dr.ate_m,
        landmarks=int(slam_map.shape[0]),
        landmarks_near_truth=int(np.sum(lm.errors_m <= SPURIOUS_GATE_M)),
        landmark_rmse_m=lm.rmse_m, spurious=lm.spurious,
        x_real_time_per_cpu_s=res.speed_x_real_time_per_cpu, x_real_time=res.speed_x_real_time,
        convert_cpu_s=convert_cpu, detection_sets=counts.landmark_sets,
        detections=counts.detections, observations_updated=s.observations_updated,
        ambiguous=s.ambiguous, lost=s.lost_declared, alignment_yaw_rad=ate.alignment.yaw_rad,
        alignment_translation_m=(float(ate.alignment.translation[0]),
                                 float(ate.alignment.translation[1])))


@dataclass(frozen=True)
class RobotJob:
    """One robot of the dataset to evaluate (a Ray task of :func:`evaluate_robot_job`)."""

    robot: int
    dataset: Path
    params_file: Path
    out_dir: Path
    start_s: float = 0.0
    duration_s: float | None = None


def evaluate_robot_job(job: RobotJob) -> RobotResult:
    """:func:`evaluate_robot` of a job (module level, for Ray)."""
    return evaluate_robot(job.robot, job.dataset, job.params_file, job.out_dir, job.start_s,
                          job.duration_s)


def summary(results: Sequence[RobotResult]) -> dict[str, Any]:
    """Medians / extremes over the robots and the targets met or missed."""
    ate = [r.ate_m for r in results]
    out: dict[str, Any] = {
        "ate_median_m": float(np.median(ate)), "ate_max_m": float(np.max(ate)),
        "ate_dead_reckoning_median_m": float(np.median([r.ate_dead_reckoning_m for r in results])),
        "landmarks_max": int(max(r.landmarks for r in results)),
        "landmark_rmse_max_m": float(np.max([r.landmark_rmse_m for r in results])),
        "spurious_total": int(sum(r.spurious for r in results)),
        "lost_total": int(sum(r.lost for r in results)),
        "x_real_time_per_cpu_s_min": float(min(r.x_real_time_per_cpu_s for r in results)),
    }
    out["targets"] = {
        "ate_median_m": (TARGETS["ate_median_m"], out["ate_median_m"] <= TARGETS["ate_median_m"]),
        "ate_max_m": (TARGETS["ate_max_m"], out["ate_max_m"] <= TARGETS["ate_max_m"]),
        "landmarks_max": (TARGETS["landmarks_max"],
                          out["landmarks_max"] <= TARGETS["landmarks_max"]),
        "landmark_rmse_m": (TARGETS["landmark_rmse_m"],
                            out["landmark_rmse_max_m"] <= TARGETS["landmark_rmse_m"]),
        "x_real_time_per_cpu_s": (TARGETS["x_real_time_per_cpu_s"],
                                  out["x_real_time_per_cpu_s_min"]
                                  >= TARGETS["x_real_time_per_cpu_s"]),
    }
    return out


def format_table(results: Sequence[RobotResult], summ: dict[str, Any]) -> str:
    """The per-robot table, a median row, the targets and met/missed per column."""
    head = ("robot", "time [s]", "ATE SLAM [m]", "ATE dead reck. [m]",
            f"landmarks (vs {TRUE_LANDMARKS})", "near truth", "landmark RMSE [m]", "spurious",
            "x real time / CPU-s")
    rows = [head] + [(str(r.robot), f"{r.duration_s:.0f}", f"{r.ate_m:.3f}",
                      f"{r.ate_dead_reckoning_m:.3f}", str(r.landmarks),
                      f"{r.landmarks_near_truth}/{TRUE_LANDMARKS}", f"{r.landmark_rmse_m:.3f}",
                      str(r.spurious), f"{r.x_real_time_per_cpu_s:.0f}") for r in results]

    def med(vals: Sequence[float], fmt: str) -> str:
        return format(float(np.median(vals)), fmt)

    rows.append(("median", med([r.duration_s for r in results], ".0f"),
                 med([r.ate_m for r in results], ".3f"),
                 med([r.ate_dead_reckoning_m for r in results], ".3f"),
                 med([r.landmarks for r in results], ".0f"),
                 med([r.landmarks_near_truth for r in results], ".0f") + f"/{TRUE_LANDMARKS}",
                 med([r.landmark_rmse_m for r in results], ".3f"),
                 med([r.spurious for r in results], ".0f"),
                 med([r.x_real_time_per_cpu_s for r in results], ".0f")))
    t = summ["targets"]

    def verdict(key: str) -> str:
        return "met" if t[key][1] else "MISSED"

    rows.append(("target", "", f"med<={t['ate_median_m'][0]}, all<={t['ate_max_m'][0]}", "",
                 f"all<={t['landmarks_max'][0]}", "", f"all<={t['landmark_rmse_m'][0]}",
                 "0 (no robot)", f"all>={t['x_real_time_per_cpu_s'][0]:.0f}"))
    ate_ok = t["ate_median_m"][1] and t["ate_max_m"][1]
    rows.append(("", "", "met" if ate_ok else "MISSED", "", verdict("landmarks_max"), "",
                 verdict("landmark_rmse_m"),
                 "met" if summ["spurious_total"] == 0 else "MISSED",
                 verdict("x_real_time_per_cpu_s")))
    widths = [max(len(row[i]) for row in rows) for i in range(len(head))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)) for row in rows]
    rule = "  ".join("-" * w for w in widths)
    lines.insert(1, rule)
    lines.insert(len(results) + 2, rule)
    lines += [
        "",
        f"ATE median {summ['ate_median_m']:.3f} m (target <= {t['ate_median_m'][0]} m): "
        f"{verdict('ate_median_m')}; worst {summ['ate_max_m']:.3f} m (<= {t['ate_max_m'][0]} "
        f"m): {verdict('ate_max_m')}; dead reckoning median "
        f"{summ['ate_dead_reckoning_median_m']:.3f} m",
        f"map size max {summ['landmarks_max']} (<= {t['landmarks_max'][0]}): "
        f"{verdict('landmarks_max')}; landmark RMSE worst {summ['landmark_rmse_max_m']:.3f} m "
        f"(<= {t['landmark_rmse_m'][0]} m): {verdict('landmark_rmse_m')}; spurious "
        f"{summ['spurious_total']} in all (none of them may be a robot)",
        f"replay speed min {summ['x_real_time_per_cpu_s_min']:.0f}x real time per CPU-second "
        f"(>= {t['x_real_time_per_cpu_s'][0]:.0f}x): {verdict('x_real_time_per_cpu_s')}",
        f"declared lost {summ['lost_total']} times in all (no robot is kidnapped: each one is "
        "false; per robot " + ", ".join(str(r.lost) for r in results) + ")",
    ]
    return "\n".join(lines)


def format_windows(windowed: Sequence[tuple[float, RobotResult]], duration_s: float) -> str:
    """The distribution over the windowed runs (each robot from each start time)."""
    ate = np.array([r.ate_m for _, r in windowed])
    spur = np.array([r.spurious for _, r in windowed])
    size = np.array([r.landmarks for _, r in windowed])
    starts = sorted({s for s, _ in windowed})
    lines = [f"{len(windowed)} runs: every robot from {', '.join(f'{s:g}' for s in starts)} s "
             f"for {duration_s:g} s",
             f"ATE median {np.median(ate):.3f} m, p75 {np.percentile(ate, 75):.3f} m, max "
             f"{ate.max():.3f} m; spurious median {np.median(spur):.0f}, total {spur.sum()}; map "
             f"size median {np.median(size):.0f}, max {size.max()}",
             "start [s]  robot  ATE [m]  landmarks  spurious  lost"]
    lines += [f"{s:9g}  {r.robot:5d}  {r.ate_m:7.3f}  {r.landmarks:9d}  {r.spurious:8d}  {r.lost:4d}"
              for s, r in sorted(windowed, key=lambda sr: (sr[0], sr[1].robot))]
    return "\n".join(lines)


def save_figure(robot: int, dataset: Path, out_dir: Path, path: Path) -> None:
    """One robot's SLAM path, dead reckoning and the map against the Vicon truth, all in
    the Vicon frame (each estimate by its own SE(2) alignment, as the ATE), as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agv_msgs_py.conventions import TOPIC_GROUND_TRUTH, TOPIC_SLAM_LANDMARKS, TOPIC_SLAM_ODOM
    from agv_slam.mrclam import dead_reckoning, load_robot
    from agv_slam.mrclam_convert import TOPIC_LANDMARKS_TRUTH

    bag = out_dir / f"robot{robot}.mcap"
    slam_bag = out_dir / f"robot{robot}_slam.mcap"
    t_gt, gt = read_odometry(bag, TOPIC_GROUND_TRUTH)
    true_lm = read_last_points(bag, TOPIC_LANDMARKS_TRUTH)
    t_est, est = read_odometry(slam_bag, TOPIC_SLAM_ODOM)
    slam_map = read_last_points(slam_bag, TOPIC_SLAM_LANDMARKS)
    ate = mt.aligned_trajectory_error(t_est, est, t_gt, gt)
    rec = load_robot(dataset, robot)
    dr = dead_reckoning(rec.odom_stamps_ns, rec.v_m_s, rec.w_rad_s)
    ate_dr = mt.aligned_trajectory_error(rec.odom_stamps_ns * 1e-9, dr, t_gt, gt)
    est_v = ate.alignment.apply_poses(est)
    dr_v = ate_dr.alignment.apply_poses(dr)
    map_v = ate.alignment.apply(slam_map)
    fig, ax = plt.subplots(figsize=(9.0, 6.0), dpi=110)
    ax.plot(gt[:, 0], gt[:, 1], color="0.35", lw=1.0, label="Vicon truth")
    ax.plot(dr_v[:, 0], dr_v[:, 1], color="tab:orange", lw=0.7, alpha=0.8,
            label=f"dead reckoning (ATE {ate_dr.ate_m:.2f} m)")
    ax.plot(est_v[:, 0], est_v[:, 1], color="tab:blue", lw=0.8,
            label=f"SLAM /slam/odom (ATE {ate.ate_m:.2f} m)")
    ax.scatter(true_lm[:, 0], true_lm[:, 1], s=90, facecolors="none", edgecolors="k",
               linewidths=1.5, label=f"true landmarks ({true_lm.shape[0]})", zorder=4)
    ax.scatter(map_v[:, 0], map_v[:, 1], s=30, marker="x", color="tab:red",
               label=f"SLAM map ({map_v.shape[0]})", zorder=5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (Vicon)")
    ax.set_ylabel("y [m] (Vicon)")
    ax.set_title(f"UTIAS MRCLAM Dataset 1, robot {robot}, unknown association "
                 f"({rec.duration_s:.0f} s)")
    ax.grid(True, lw=0.3)
    ax.legend(loc="upper left", fontsize=8, framealpha=0.9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(float(obj)) else None
    if isinstance(obj, (np.integer, np.bool_)):
        return obj.item()
    return obj


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--params-file", type=Path, default=DEFAULT_PARAMS)
    ap.add_argument("--dataset", type=Path, default=DEFAULT_DATASET)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--start-s", type=float, default=0.0)
    ap.add_argument("--duration-s", type=float, default=None)
    ap.add_argument("--windows", default="",
                    help="comma-separated start times [s]: also every robot from each, for "
                    "--window-duration-s, summarized as a distribution")
    ap.add_argument("--window-duration-s", type=float, default=1000.0)
    ap.add_argument("--figure", type=Path, default=None,
                    help="PNG of the first robot's paths and map against the truth")
    ap.add_argument("--report", type=Path, default=None,
                    help="also write the table as a results page (docs/results/eval_real.md)")
    ap.add_argument("--serial", action="store_true",
                    help="one robot after the other in this process (default: Ray tasks)")
    ap.add_argument("--workers", type=int, default=None,
                    help="CPUs of the local Ray cluster (default: every core)")
    ap.add_argument("--address", default=None, help="join a running Ray cluster")
    args = ap.parse_args(argv)

    from bench.fanout import Failure, fan_out, shutdown

    results: list[RobotResult] = []
    failed: list[str] = []
    wall0 = time.perf_counter()
    jobs = [RobotJob(k, args.dataset.resolve(), args.params_file.resolve(), args.out.resolve(),
                     args.start_s, args.duration_s) for k in args.robots]
    starts = [float(s) for s in args.windows.split(",") if s.strip()]
    window_jobs = [RobotJob(k, args.dataset.resolve(), args.params_file.resolve(),
                            (args.out / f"window_{s:g}").resolve(), s, args.window_duration_s)
                   for s in starts for k in args.robots]
    windowed: list[tuple[float, RobotResult]] = []
    try:
        # The robots as Ray tasks (bench/fanout.py, the path of make replay-all), or serially.
        for job, outcome in fan_out(evaluate_robot_job, jobs + window_jobs, serial=args.serial,
                                    address=args.address, workers=args.workers):
            if isinstance(outcome, Failure):
                failed.append(f"robot {job.robot} from {job.start_s:g} s: {outcome.text}")
                print(f"eval-real: robot {job.robot}: {outcome.kind}: {outcome.text}",
                      file=sys.stderr)
                continue
            r = outcome
            if job in window_jobs:
                windowed.append((job.start_s, r))
                continue
            results.append(r)
            print(f"eval-real: robot {r.robot}: ATE {r.ate_m:.3f} m (dead reckoning "
                  f"{r.ate_dead_reckoning_m:.3f} m), {r.landmarks} landmarks", flush=True)
    finally:
        shutdown()
    results.sort(key=lambda r: args.robots.index(r.robot))
    if not results:
        return 1
    summ = summary(results)
    print()
    print(f"UTIAS MRCLAM Dataset 1, unknown association (barcodes dropped), params "
          f"{args.params_file}")
    print(format_table(results, summ))
    windows_text = format_windows(windowed, args.window_duration_s) if windowed else ""
    if windows_text:
        print()
        print(windows_text)
    args.out.mkdir(parents=True, exist_ok=True)
    doc = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "params_file": str(args.params_file), "dataset": str(args.dataset),
        "window": {"start_s": args.start_s, "duration_s": args.duration_s},
        "spurious_gate_m": SPURIOUS_GATE_M, "robots": [asdict(r) for r in results],
        "summary": summ, "failed": failed,
        "windows": [{"start_s": s, **asdict(r)} for s, r in windowed],
        "wall_s": time.perf_counter() - wall0, "load_average": list(os.getloadavg()),
    }
    if args.figure is not None:
        save_figure(results[0].robot, args.dataset, args.out, args.figure)
        print(f"-> {args.figure}")
    if args.report is not None:
        from bench.results_page import write_page

        write_page(args.report, "Real data: UTIAS MRCLAM Dataset 1", "make eval-real",
                   f"`slam_offline` per robot with `{os.path.relpath(args.params_file)}`, "
                   "unknown association (barcodes dropped); ATE after an SE(2) alignment "
                   "(as `evo_ape --align`); landmarks against the 15 surveyed ones; "
                   f"{doc['wall_s']:.0f} s wall ({'serial' if args.serial else 'Ray'}).\n\n"
                   f"```\n{format_table(results, summ)}\n```"
                   + (f"\n\n```\n{windows_text}\n```" if windows_text else "")
                   + (f"\n\nFailed: {'; '.join(failed)}" if failed else ""))
        print(f"-> {args.report}")
    path = args.out / "results.json"
    path.write_text(json.dumps(_json_safe(doc), indent=2) + "\n", encoding="utf-8")
    print(f"-> {path}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
