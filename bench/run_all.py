"""Every benchmark, one table: ``make bench`` (``python bench/run_all.py``).

    python bench/run_all.py [--quick] [--only detector ekf association rclpy offline live]
                            [--domain-id N] [--out out/bench/results.json]

Sections: detector (spike and cluster per 361-beam scan), relocalization (global
relocalization's CPU per scan at 1000 map landmarks), ekf (per-scan predict +
observe against the targets, the sequential core and the dense baseline for n = 10 …
2000 landmarks, memory of P), association (JCBB + batched update vs the
sequential nearest neighbour on cluttered synthetic laps), rclpy (message <-> numpy both ways, CDR
serialization), offline (``slam_offline`` in × real time per CPU-second on the sample bag,
a 10-sim-minute synthetic bag and the first 600 s of a synthetic 1-hour 1000-rod bag,
each replayed twice: byte-identical), live (the whole stack over DDS: scan→/cmd_vel latency,
CPU per node, dropped scans at a 25 Hz LMS and a 75 Hz LMS with 50 and 75 Hz joint
states). Prints the machine and the
table, writes the JSON (every number and the per-section details) and exits 0 — a
missed target is a result (MISS in the table), not a failure; exit 1 only when a
section could not run.

BLAS runs single-threaded here (OPENBLAS_NUM_THREADS=1 unless set): the nodes are
single-threaded processes on a 2-core machine shared with other work, so per-core cost
is what matters; the ekf section repeats n = 200 with the all-core BLAS in a child
process for comparison. The live stack gets the environment as the demo has it.
"""

from __future__ import annotations

import os
import sys

_BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_USER_BLAS = {k: os.environ[k] for k in _BLAS_VARS if k in os.environ}
for _k in _BLAS_VARS:  # before numpy is imported (OpenBLAS reads them once)
    os.environ.setdefault(_k, "1")

import argparse  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from pathlib import Path  # noqa: E402

if not __package__:  # `python bench/run_all.py`: the repo root makes `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.bench_common import (  # noqa: E402
    OUT_DIR,
    SectionResult,
    format_table,
    machine_info,
    machine_line,
    write_results,
)

SECTIONS = ("detector", "ekf", "association", "relocalization", "rclpy", "offline", "live")


def _live_environment() -> None:
    """Children of the live section get the user's BLAS settings, not the bench's."""
    for k in _BLAS_VARS:
        if k in _USER_BLAS:
            os.environ[k] = _USER_BLAS[k]
        else:
            os.environ.pop(k, None)


def run_section(name: str, args: argparse.Namespace) -> SectionResult:
    t0 = time.perf_counter()
    try:
        if name == "detector":
            from bench import bench_detector as m
            res = m.run(quick=args.quick)
        elif name == "ekf":
            from bench import bench_ekf as m
            res = m.run(quick=args.quick)
        elif name == "association":
            from bench import bench_association as m
            res = m.run(quick=args.quick)
        elif name == "relocalization":
            from bench import bench_lost_replay, bench_relocalization
            res = bench_relocalization.run(quick=args.quick)
            lost = bench_lost_replay.run(quick=args.quick)  # slam_offline while searching
            res.rows.extend(lost.rows)
            res.details["lost_replay"] = lost.details
        elif name == "rclpy":
            from bench import bench_rclpy as m
            res = m.run(quick=args.quick)
        elif name == "offline":
            from bench import bench_offline as m
            res = m.run(quick=args.quick)
        else:
            from bench import bench_live as m
            saved = dict(os.environ)
            _live_environment()
            try:
                res = m.run(quick=args.quick, domain_id=args.domain_id)
            finally:
                os.environ.clear()
                os.environ.update(saved)
    except Exception as exc:  # noqa: BLE001 - report and go on with the other sections
        res = SectionResult(name, error=f"{type(exc).__name__}: {exc}")
        res.details["traceback"] = traceback.format_exc()
    res.wall_s = time.perf_counter() - t0
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes: a smoke run (~1-2 min)")
    ap.add_argument("--only", nargs="+", choices=SECTIONS, default=list(SECTIONS))
    ap.add_argument("--domain-id", type=int, default=None,
                    help="ROS domain of the live section (default: $ROS_DOMAIN_ID, else one "
                    "reserved with domain_coordinator)")
    ap.add_argument("--out", default=str(OUT_DIR / "results.json"))
    ap.add_argument("--report", default=None,
                    help="also write the table as a results page (docs/results/bench.md)")
    args = ap.parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    t0 = time.perf_counter()
    info_start = machine_info()
    results = []
    for name in [s for s in SECTIONS if s in args.only]:
        print(f"[bench] {name} ...", flush=True)
        r = run_section(name, args)
        status = f"error: {r.error}" if r.error else f"{len(r.rows)} rows"
        print(f"[bench] {name}: {status} ({r.wall_s:.1f} s)", flush=True)
        results.append(r)
    info = machine_info()
    info["loadavg_at_start"] = info_start["loadavg_1_5_15"]
    info["blas_threads_bench"] = os.environ.get("OPENBLAS_NUM_THREADS", "default")
    info["bench_wall_s"] = round(time.perf_counter() - t0, 1)
    rows = [row for r in results for row in r.rows]
    print()
    print(machine_line(info) + f"; load avg at start {info_start['loadavg_1_5_15'][0]:.2f}; "
          f"bench BLAS threads {info['blas_threads_bench']}; "
          f"{'quick' if args.quick else 'full'} run in {info['bench_wall_s']:.0f} s")
    print(format_table(rows))
    for r in results:
        if r.error:
            print(f"\n[bench] section {r.name} FAILED: {r.error}")
            print(r.details.get("traceback", ""))
    prof = next((r.details.get("profile_sample_tottime") for r in results if r.name == "offline"),
                None)
    if prof:
        print("\n[bench] offline target missed: profile of slam_offline's loop on the sample bag")
        print("\n".join(str(prof).strip().splitlines()[:30]))
    out = Path(args.out)
    write_results(out, info, results, {"quick": args.quick, "only": args.only,
                                       "domain_id": args.domain_id})
    print(f"\n[bench] results: {out}")
    if args.report:
        from bench.results_page import write_page

        write_page(args.report, "Benchmarks", "make bench",
                   f"{'Quick' if args.quick else 'Full'} run of {', '.join(args.only)} in "
                   f"{info['bench_wall_s']:.0f} s; BLAS threads {info['blas_threads_bench']}. "
                   "What each row measures: docs/performance.md.\n\n" + format_table(rows))
        print(f"[bench] page: {args.report}")
    return 1 if any(r.error for r in results) else 0


if __name__ == "__main__":
    raise SystemExit(main())
