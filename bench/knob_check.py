"""Check the hard profile's knobs against the sweep: the profile as shipped and with each
knob at another value, 50 seeds each, one table.

    python -m bench.knob_check [--seeds 50] [--out out/knobs] [--resume]
        [--report docs/results/knobs.md]

Each variant is ``make sweep``'s ``hard`` scenario with ``--param`` overrides
(bench/sweep.py, Ray on a local cluster); a knob stays in bringup/stack_hard.yaml only where
the table shows what it buys. ``--resume`` reuses the rows already in ``OUT/<variant>/``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if not __package__:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import sweep as sw  # noqa: E402
from bench.fanout import REPO_ROOT, shutdown  # noqa: E402

#: (variant, what it changes, overrides): the shipped profile first.
VARIANTS: tuple[tuple[str, str, tuple[tuple[str, Any], ...]], ...] = (
    ("base", "bringup/stack_hard.yaml as shipped", ()),
    ("noclutter", "no landmark-versus-clutter evidence (landmarks.clutter_probability 0)",
     (("ekf_slam.landmarks.clutter_probability", [0.0, 0.0, 0.0, 0.0]),)),
    ("tentspan15", "tentative landmarks need sightings spanning 1.5 s (shipped: 0.5 s)",
     (("ekf_slam.landmarks.tentative_min_span_s", 1.5),)),
    ("tentspan10", "... 1.0 s", (("ekf_slam.landmarks.tentative_min_span_s", 1.0),)),
    ("tentspan0", "... no span", (("ekf_slam.landmarks.tentative_min_span_s", 0.0),)),
)


def row_of(name: str, what: str, params: tuple[tuple[str, Any], ...],
           summ: dict[str, Any]) -> str:
    s = summ["hard"]
    n = s["runs"] - s["failed"]
    med_t, p95_t, _ = s["tracking_rmse_m"]
    med_s, p95_s, _ = s["slam_ate_m"]
    over = " ".join(f"`{k}={v}`" for k, v in params) or "–"
    return (f"| {name} | {what} | {over} | {s['all_targets']}/{n} | {n - s['clutter_runs']}/{n} "
            f"| {n - s['spurious_runs']}/{n} | {s['slam_error_runs']} | {100 * med_t:.2f} / "
            f"{100 * p95_t:.2f} | {100 * med_s:.2f} / {100 * p95_s:.2f} | "
            f"{s['nees_mean'][0]:.2f} |")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.knob_check",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--out", type=Path, default=REPO_ROOT / "out" / "knobs")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--address", default=None)
    ap.add_argument("--report", type=Path, default=None)
    args = ap.parse_args(argv)
    lines = ["| variant | what | overrides | all demo targets | no clutter | no spurious | "
             "runs with ERROR (lost) | tracking RMSE cm (median / p95) | SLAM cm (median / p95)"
             " | mean NEES |", "|---|---|---|---|---|---|---|---|---|---|"]
    try:
        for name, what, params in VARIANTS:
            out = (args.out / name).resolve()
            ns = sw.build_parser().parse_args(
                ["--scenarios", "hard", "--seeds", str(args.seeds), "--out", str(out)])
            ns.param = [f"{k}={v}" for k, v in params]
            rows = sw.run_sweep(sw.make_jobs(ns, out), out, resume=args.resume,
                                address=args.address, workers=args.workers)
            lines.append(row_of(name, what, params, sw.summarize(rows)))
            print(lines[-1], flush=True)
    finally:
        shutdown()
    table = "\n".join(lines)
    print(table)
    if args.report is not None:
        from bench.results_page import write_page

        write_page(args.report, "The hard profile's knobs against the sweep",
                   "python -m bench.knob_check",
                   f"`make sweep`'s `hard` scenario, {args.seeds} seeds per variant "
                   "(bench/sweep.py, the in-process closed loop); each variant changes one "
                   "knob of bringup/stack_hard.yaml.\n\n" + table)
        print(f"-> {args.report}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
