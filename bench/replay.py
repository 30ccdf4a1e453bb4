"""Replays scored against the truth: ``slam_offline`` on a bag, then its estimates against
the bag's ``/ground_truth`` (and its map against the rods, where they are known).

    python -m bench.replay DIR [DIR|BAG ...] [--params-file bringup/stack.yaml]
        [--out out/replay-all] [--serial] [--workers N] [--address ADDR]

``make replay-all DIR=...``: every ``*.mcap`` under the given folders (or the bags named)
as a Ray task (bench/fanout.py), a row each in ``OUT/rows.jsonl``, a table at the end.
A bag without ``/ground_truth`` is replayed and reported as ``no_ground_truth``; a
truncated bag is replayed up to its last complete chunk (status ``truncated``); a bag
that cannot be read at all becomes an ``error`` row. The rods come from the bag's
``/world/markers`` (the simulator's latched world) when it has them.

Design notes: ``docs/design.md`` (bench/sweep.py).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

if not __package__:  # `python bench/replay.py`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.fanout import REPO_ROOT, Failure, fan_out, shutdown  # noqa: E402
from bench.rows import append_row, json_safe, read_rows  # noqa: E402

DEFAULT_OUT = REPO_ROOT / "out" / "replay-all"
DEFAULT_PARAMS = REPO_ROOT / "bringup" / "stack.yaml"
#: Output bags of these tools, skipped when a folder is searched for bags.
OUTPUT_SUFFIXES = ("_slam.mcap", ".slam.mcap")


def read_odometry(path: Path, topic: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stamps [s], (N, 3) poses and (N, 3, 3) covariances over (x, y, yaw) of an Odometry
    topic; the last message of each stamp (a correction supersedes its prediction)."""
    from agv_msgs_py.cdr import decode_header, doubles_after_header
    from agv_msgs_py.geometry import quaternion_to_yaw
    from agv_msgs_py.mcap_io import read_messages

    by_stamp: dict[int, tuple[tuple[float, float, float], np.ndarray]] = {}
    idx = np.ix_((0, 1, 5), (0, 1, 5))
    for bm in read_messages(path, topics=[topic]):
        v = doubles_after_header(bm.data, 7 + 36, strings=1)
        x, y, _, qx, qy, qz, qw = v[:7]
        cov = np.asarray(v[7:], dtype=float).reshape(6, 6)[idx]
        by_stamp[decode_header(bm.data).stamp_ns] = ((x, y, quaternion_to_yaw(qx, qy, qz, qw)),
                                                     cov)
    stamps = sorted(by_stamp)
    return (np.asarray(stamps, dtype=float) * 1e-9,
            np.asarray([by_stamp[s][0] for s in stamps], dtype=float).reshape(-1, 3),
            np.asarray([by_stamp[s][1] for s in stamps], dtype=float).reshape(-1, 3, 3))


def read_last_points(path: Path, topic: str) -> np.ndarray:
    """(N, 2) points of the last PoseArray on ``topic`` (no message: none)."""
    from agv_msgs_py.cdr import decode_pose_array
    from agv_msgs_py.mcap_io import read_messages

    pts = np.zeros((0, 2))
    for bm in read_messages(path, topics=[topic]):
        pts = decode_pose_array(bm.data).points_xy()
    return pts


def read_world_rods(path: Path) -> np.ndarray | None:
    """(N, 2) rod centres of the simulator's ``/world/markers`` in a bag (None if absent)."""
    from agv_msgs_py.conventions import TOPIC_WORLD_MARKERS
    from agv_msgs_py.mcap_io import deserialize, read_messages

    rods = None
    for bm in read_messages(path, topics=[TOPIC_WORLD_MARKERS]):
        msg = deserialize(bm)
        pts = [(m.pose.position.x, m.pose.position.y) for m in msg.markers
               if m.ns == "world_rods" and m.action == m.ADD]
        rods = np.asarray(pts, dtype=float).reshape(-1, 2)
    return rods


def score_replay(bag: Path, out: Path, slam_cfg: Any, det_cfg: Any, *,
                 rods: np.ndarray | None = None, landmarks: str = "auto") -> dict[str, Any]:
    """``slam_offline`` of ``bag`` into ``out``, scored: the row fields of bench.sweep.

    Raises McapError when the bag cannot be replayed at all."""
    from agv_msgs_py.conventions import TOPIC_GROUND_TRUTH, TOPIC_SLAM_LANDMARKS, TOPIC_SLAM_ODOM
    from agv_msgs_py.mcap_io import McapTruncatedWarning
    from agv_slam.offline import replay
    from bringup import closed_loop as cl
    from bringup import metrics as mt

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", McapTruncatedWarning)
        res = replay(str(bag), str(out), slam_cfg, det_cfg, landmarks)
        t_gt, gt, _ = read_odometry(bag, TOPIC_GROUND_TRUTH)
        if rods is None:
            rods = read_world_rods(bag)
    truncated = [str(w.message).splitlines()[0] for w in caught
                 if issubclass(w.category, McapTruncatedWarning)]
    t_est, est, cov = read_odometry(out, TOPIC_SLAM_ODOM)
    slam_map = read_last_points(out, TOPIC_SLAM_LANDMARKS)
    row: dict[str, Any] = {
        "status": "truncated" if truncated else "ok", "failure": "; ".join(truncated[:1]),
        "sim_s": res.bag_duration_s, "landmarks": int(slam_map.shape[0]),
        "x_real_time_per_cpu_s": res.speed_x_real_time_per_cpu,
        "detection_sets": res.stats.detections, "resets": res.stats.resets}
    if not gt.shape[0]:
        row.update(status="no_ground_truth",
                   failure=f"{bag}: no {TOPIC_GROUND_TRUTH}: replayed, not scored")
        return row
    err = mt.pose_errors_vs_truth(t_est, est, t_gt, gt)
    summ = err.summary()
    row.update(slam_ate_m=summ["rmse_m"], slam_max_m=summ["max_m"],
               slam_yaw_rmse_rad=summ["yaw_rmse_rad"])
    if t_est.size >= 2:
        row["slam_ate_aligned_m"] = mt.aligned_trajectory_error(t_est, est, t_gt, gt).ate_m
    ns = cl.nees_summary(t_est, cl.pose_nees(t_est, est, cov, t_gt, gt))
    row.update(nees_mean=ns["mean"], nees_in_band_share=ns["in_band_share"],
               nees_series=ns["series"], nees_series_period_s=ns["series_period_s"])
    if rods is not None and rods.shape[0]:
        match = mt.match_landmarks(slam_map, rods)
        lm = mt.landmark_summary(match)
        row.update(landmark_rmse_m=lm["rmse_m"], mapped=lm["mapped"],
                   duplicates=lm["duplicates"], spurious=lm["spurious"])
    return row


@dataclass(frozen=True)
class ReplayJob:
    """One bag to replay with a params file; outputs under ``out_dir``."""

    bag: str
    params_file: str
    out_dir: str


def replay_job(job: ReplayJob) -> dict[str, Any]:
    """The Ray task of ``make replay-all``: one scored replay."""
    from agv_slam.offline import load_configs

    c0, w0 = time.process_time(), time.perf_counter()
    slam_cfg, det_cfg = load_configs(job.params_file)
    with tempfile.TemporaryDirectory(dir=job.out_dir) as tmp:
        row = score_replay(Path(job.bag), Path(tmp) / "slam.mcap", slam_cfg, det_cfg)
    row.update(key=f"bag/{job.bag}", bag=job.bag, scenario="bag",
               cpu_s=time.process_time() - c0, wall_s=time.perf_counter() - w0)
    return row


def find_bags(paths: Sequence[Path]) -> list[Path]:
    """The ``*.mcap`` files under folders (recursively) and the files named, sorted."""
    bags: list[Path] = []
    for p in paths:
        if p.is_dir():
            bags += [b for b in sorted(p.rglob("*.mcap"))
                     if not b.name.endswith(OUTPUT_SUFFIXES)]
        elif p.is_file():
            bags.append(p)
        else:
            raise ValueError(f"{p}: no such file or folder")
    return bags


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    def cm(v: Any) -> str:
        return "–" if v is None or not math.isfinite(v) else f"{100 * v:.2f}"

    lines = ["| bag | status | bag s | SLAM error cm (RMS / max) | landmarks | landmark RMSE cm "
             "| mean NEES | × real time per CPU-s |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        nees = r.get("nees_mean")
        lines.append(
            f"| {Path(r['bag']).name} | {r['status']} | {r.get('sim_s', math.nan):.1f} | "
            f"{cm(r.get('slam_ate_m'))} / {cm(r.get('slam_max_m'))} | {r.get('landmarks', '–')} | "
            f"{cm(r.get('landmark_rmse_m'))} | "
            f"{'–' if nees is None or not math.isfinite(nees) else f'{nees:.2f}'} | "
            f"{r.get('x_real_time_per_cpu_s', math.nan):.0f} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.replay",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("paths", nargs="+", type=Path, help="folders (searched for *.mcap) or bags")
    ap.add_argument("--params-file", type=Path, default=DEFAULT_PARAMS)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--serial", action="store_true", help="run in this process, no Ray")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--address", default=None, help="join a running Ray cluster")
    args = ap.parse_args(argv)
    try:
        bags = find_bags(args.paths)
        if not bags:
            raise ValueError(f"no *.mcap under {', '.join(map(str, args.paths))}")
        from agv_slam.offline import load_configs

        load_configs(str(args.params_file))  # a bad file refuses to start
    except (ValueError, OSError) as exc:
        print(f"replay-all: error: {exc}", file=sys.stderr)
        return 2
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    rows_path = out / "rows.jsonl"
    rows_path.unlink(missing_ok=True)
    jobs = [ReplayJob(str(b.resolve()), str(args.params_file.resolve()), str(out)) for b in bags]
    print(f"replay-all: {len(jobs)} bags, {'serially' if args.serial else 'on Ray'}",
          file=sys.stderr, flush=True)
    try:
        for job, outcome in fan_out(replay_job, jobs, serial=args.serial, address=args.address,
                                    workers=args.workers):
            row = ({"key": f"bag/{job.bag}", "bag": job.bag, "scenario": "bag",
                    "status": outcome.kind, "failure": outcome.text}
                   if isinstance(outcome, Failure) else outcome)
            append_row(rows_path, row)
            print(f"replay-all: {Path(job.bag).name}: {row['status']}"
                  + (f" ({row['failure']})" if row.get("failure") else ""),
                  file=sys.stderr, flush=True)
    finally:
        shutdown()
    rows = sorted(read_rows(rows_path), key=lambda r: r["bag"])
    print(format_table(rows))
    (out / "summary.json").write_text(json.dumps(json_safe(rows), indent=2) + "\n",
                                      encoding="utf-8")
    print(f"-> {rows_path}")
    return 1 if any(r["status"] in ("error", "worker_died") for r in rows) else 0


if __name__ == "__main__":
    raise SystemExit(main())
