"""The same sweep serially and on Ray: identical rows, and what Ray costs.

    python -m bench.ray_check [--scenarios default,hard] [--seeds 50] [--workers 2]
        [--out out/ray_check] [--report docs/results/ray_vs_serial.md]

Runs the sweep's jobs once in this process (``--serial``) and once as Ray tasks on a local
cluster of ``--workers`` CPUs, then compares the rows field by field (all but the
:data:`bench.sweep.VOLATILE` ones) and the costs: Ray's overhead is the wall time the
cluster needed beyond the runs' own CPU time spread over its workers,
``(workers × wall_ray − Σ cpu_s) / Σ cpu_s``, next to the serial runner's
``(wall_serial − Σ cpu_s) / Σ cpu_s`` on the same rows.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

if not __package__:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import sweep as sw  # noqa: E402
from bench.fanout import REPO_ROOT, init_ray, shutdown  # noqa: E402


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.ray_check",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", default="default,hard")
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=REPO_ROOT / "out" / "ray_check")
    ap.add_argument("--report", type=Path, default=None)
    args = ap.parse_args(argv)
    ns = sw.build_parser().parse_args(["--scenarios", args.scenarios, "--seeds",
                                       str(args.seeds)])
    results = {}
    for mode in ("serial", "ray"):
        out = (args.out / mode).resolve()
        jobs = sw.make_jobs(ns, out)
        if mode == "ray":
            t_init = time.perf_counter()
            init_ray(workers=args.workers)
            init_s = time.perf_counter() - t_init
        t0 = time.perf_counter()
        rows = sw.run_sweep(jobs, out, serial=(mode == "serial"), workers=args.workers)
        results[mode] = (rows, time.perf_counter() - t0)
    shutdown()
    (s_rows, s_wall), (r_rows, r_wall) = results["serial"], results["ray"]
    a = {r["key"]: sw.deterministic(r) for r in s_rows}
    b = {r["key"]: sw.deterministic(r) for r in r_rows}
    differ = sorted(k for k in a if a[k] != b.get(k))
    cpu_s = sum(r.get("cpu_s") or 0.0 for r in s_rows)
    cpu_r = sum(r.get("cpu_s") or 0.0 for r in r_rows)
    over_r = (args.workers * r_wall - cpu_r) / cpu_r
    over_s = (s_wall - cpu_s) / cpu_s
    table = "\n".join([
        "| runner | runs | wall s | Σ CPU-s of the runs | overhead |",
        "|---|---|---|---|---|",
        f"| serial (this process) | {len(s_rows)} | {s_wall:.1f} | {cpu_s:.1f} | "
        f"{100 * over_s:.1f} % (wall − CPU) / CPU |",
        f"| Ray, {args.workers} workers | {len(r_rows)} | {r_wall:.1f} | {cpu_r:.1f} | "
        f"{100 * over_r:.1f} % ({args.workers} × wall − CPU) / CPU |",
        "",
        f"Rows identical field by field (all but {', '.join(sw.VOLATILE)}): "
        f"{len(a) - len(differ)} of {len(a)}"
        + (f"; differing: {', '.join(differ[:10])}" if differ else "") + ".",
        f"Starting the local cluster (`ray.init`) took {init_s:.1f} s before the first task "
        "(not in the Ray wall time above).",
        f"Speed-up of the sweep: {s_wall / r_wall:.2f}x on {args.workers} workers."])
    print(table)
    if args.report is not None:
        from bench.results_page import write_page

        write_page(args.report, "The sweep serially and on Ray", "python -m bench.ray_check",
                   f"Scenarios {args.scenarios}, {args.seeds} seeds each: the same jobs of "
                   "bench/sweep.py run in one process, then as Ray tasks on a local cluster "
                   "(127.0.0.1).\n\n" + table)
        print(f"-> {args.report}")
    return 0 if not differ else 1


if __name__ == "__main__":
    raise SystemExit(main())
