"""Does the in-process closed loop agree with the DDS stack? Medians over seeds against the
spread of ``make demo`` runs, per profile.

    python -m bench.loop_vs_dds [--runs 3] [--dds-dirs DIR ...] [--sweep out/sweep/rows.jsonl]
        [--report docs/results/closed_loop_vs_dds.md]

With ``--runs N`` it first runs ``bringup/demo.py --profile P --seed S`` for S = 1..N per
profile (real nodes over DDS, 1.5x real time, each on its own reserved ROS domain,
loopback only) into ``out/loop_vs_dds/P_S``; ``--dds-dirs`` takes existing demo outputs
instead (their ``metrics.json`` and ``stack.yaml`` say the profile). The loop's side is the
``default`` and ``hard`` rows of a sweep (``make sweep``). A metric agrees when the loop's
median over seeds lies within [min, max] of the DDS runs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

if not __package__:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.fanout import REPO_ROOT  # noqa: E402
from bench.rows import read_rows  # noqa: E402

METRICS = (("tracking RMSE", ("tracking", "rmse_m"), "tracking_rmse_m"),
           ("tracking max", ("tracking", "max_m"), "tracking_max_m"),
           ("SLAM pose RMSE", ("slam_pose", "rmse_m"), "slam_ate_m"),
           ("landmark RMSE", ("landmarks", "rmse_m"), "landmark_rmse_m"))


def run_demos(runs: int, out: Path) -> list[Path]:
    dirs = []
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": os.environ.get(
        "ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")}
    for profile in ("default", "hard"):
        for seed in range(1, runs + 1):
            d = out / f"{profile}_{seed}"
            print(f"loop-vs-dds: make demo --profile {profile} --seed {seed} -> {d}",
                  file=sys.stderr, flush=True)
            subprocess.run([sys.executable, str(REPO_ROOT / "bringup" / "demo.py"), "--profile",
                            profile, "--seed", str(seed), "--output", str(d), "--no-check"],
                           check=True, env=env, stdout=subprocess.DEVNULL)
            dirs.append(d)
    return dirs


def profile_of(d: Path) -> str:
    stack = d / "stack.yaml"
    return "hard" if stack.exists() and "stack_hard.yaml" in stack.read_text()[:400] else "default"


def compare(dds_dirs: Sequence[Path], rows: Sequence[dict]) -> tuple[str, bool]:
    lines = ["| profile | metric | DDS runs: values (min – max) | in-process: median over seeds "
             "(p5 – p95) | median within the DDS spread |", "|---|---|---|---|---|"]
    all_ok = True
    for profile in ("default", "hard"):
        ms = [json.loads((d / "metrics.json").read_text()) for d in dds_dirs
              if profile_of(d) == profile]
        loop = [r for r in rows if r["scenario"] == profile and r.get("tracking_rmse_m")]
        if not ms or not loop:
            continue
        for name, path, col in METRICS:
            dds = [float(m[path[0]][path[1]]) for m in ms]
            vals = np.asarray([r[col] for r in loop if r.get(col) is not None], dtype=float)
            med = float(np.median(vals))
            ok = min(dds) <= med <= max(dds)
            all_ok &= ok
            lines.append(
                f"| {profile} | {name} | {', '.join(f'{100 * v:.2f}' for v in dds)} cm "
                f"({100 * min(dds):.2f} – {100 * max(dds):.2f}) | {100 * med:.2f} cm "
                f"({100 * np.percentile(vals, 5):.2f} – {100 * np.percentile(vals, 95):.2f}), "
                f"{vals.size} seeds | {'yes' if ok else 'no'} |")
    return "\n".join(lines), all_ok


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.loop_vs_dds",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=0, help="DDS demo runs per profile to make")
    ap.add_argument("--dds-dirs", type=Path, nargs="*", default=[],
                    help="existing demo output folders (metrics.json)")
    ap.add_argument("--out", type=Path, default=REPO_ROOT / "out" / "loop_vs_dds")
    ap.add_argument("--sweep", type=Path, default=REPO_ROOT / "out" / "sweep" / "rows.jsonl")
    ap.add_argument("--report", type=Path, default=None)
    args = ap.parse_args(argv)
    dirs = list(args.dds_dirs)
    if args.runs:
        dirs += run_demos(args.runs, args.out)
    rows = read_rows(args.sweep)
    if not dirs or not rows:
        print("loop-vs-dds: error: need DDS runs (--runs or --dds-dirs) and sweep rows "
              f"({args.sweep})", file=sys.stderr)
        return 2
    table, ok = compare(dirs, rows)
    print(table)
    if args.report is not None:
        from bench.results_page import write_page

        write_page(args.report, "The in-process closed loop against the DDS stack",
                   "python -m bench.loop_vs_dds", "\n".join([
                       "DDS: `bringup/demo.py --profile P --seed S` (separate node processes, "
                       "FastDDS on loopback, 1.5x real time). In-process: the same profile's "
                       "rows of `make sweep` (bringup/closed_loop.py, seeds 0-49, delays of "
                       "bench/bench_live.py's scan → /cmd_vel median, scaled by the real-time "
                       "factor).", "", table]))
        print(f"-> {args.report}")
    return 0 if ok else 3


if __name__ == "__main__":
    raise SystemExit(main())
