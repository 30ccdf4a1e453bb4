"""``make sweep``: Monte Carlo runs, scenarios × seeds, as Ray tasks; one row per run.

    python -m bench.sweep [--scenarios default,hard,large:10] [--seeds 50] [--seed-start 0]
        [--bags BAG ...] [--param NODE.PARAM=VALUE ...] [--out out/sweep] [--resume]
        [--serial] [--workers N] [--address ADDR] [--report docs/results/sweep.md]

Each run is one trajectory of the in-process closed loop (``bringup.closed_loop``: the
simulator, detector, SLAM pipeline and tracker cores on one simulated clock, seeded), or
for ``large`` and ``--bags`` an open-loop ``slam_offline`` replay scored against the bag's
``/ground_truth``. Rows are appended to ``OUT/rows.jsonl`` as runs finish, so an
interrupted sweep loses nothing written and ``--resume`` runs only what is missing.
At the end: a summary table (median, p95, max per metric; the pass rate of each demo
target) printed and written to ``OUT/summary.md`` (and ``--report``), and the figures
``OUT/distributions.png`` (ATE and tracking RMSE per scenario) and ``OUT/nees.png`` (the
pose NEES averaged over the runs against the 95 % χ² band of that many runs).

Scenarios: ``default`` (stack.yaml, the default hall), ``hard`` (the hard profile),
``hard_geometry`` (the hard profile with each true wheel scale drawn in 1 ± 1 %,
calibration on), ``large`` (the 1000-rod loop, open loop, 120 s, ``slam_offline``).
A seed drives the sensor noise, the true start pose, the walkers and (hard_geometry) the
wheel geometry. ``--param`` overrides a node parameter in every closed-loop run
(``--param ekf_slam.landmarks.tentative_min_span_s=1.0``): an unknown name refuses to start (exit 2).

Ray: a local cluster on 127.0.0.1 is started in-process (``--workers``, default every
core), or ``--address`` / ``RAY_ADDRESS`` joins one (``ray start --head
--node-ip-address=127.0.0.1``); the dashboard and usage statistics are off. ``--serial``
runs the same rows in this process; apart from ``cpu_s``, ``wall_s`` and ``attempt`` the
rows are identical (``DETERMINISTIC`` fields). ``--fault SCENARIO:SEED:KIND`` (raise,
kill-once, kill-always) injects a failure into one run, to check the runner's handling.

Exit codes: 0 every run finished (a missed target is a result), 1 a run failed (error,
worker died), 2 bad options.

Design notes: ``docs/design.md`` (bench/sweep.py).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import tempfile
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

if not __package__:  # `python bench/sweep.py`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.fanout import REPO_ROOT, Failure, fan_out, shutdown  # noqa: E402
from bench.rows import append_row, json_safe, read_rows  # noqa: E402

EXIT_FAILED, EXIT_BAD_OPTIONS = 1, 2
DEFAULT_OUT = REPO_ROOT / "out" / "sweep"
ROWS_FILE = "rows.jsonl"
#: Bag seconds of the ``large`` scenario's open-loop run.
LARGE_DURATION_S = 120.0
#: Row fields that vary between identical runs (machine load, Ray's retries).
VOLATILE = ("cpu_s", "wall_s", "x_real_time_per_cpu_s", "attempt", "worker_pid")
#: The targets of ``make demo`` a row passes or misses (bringup.metrics.TARGETS).
TARGET_COLUMNS = (("tracking_rmse_m", "tracking RMSE ≤ 3 cm"), ("tracking_max_m",
                  "tracking max ≤ 10 cm"), ("slam_ate_m", "SLAM ≤ 3 cm"),
                  ("landmark_rmse_m", "landmarks ≤ 3 cm"))
FAULT_KINDS = ("raise", "kill-once", "kill-always")


@dataclass(frozen=True)
class Scenario:
    """A kind of run: ``loop`` (closed loop on a profile) or ``large`` (open-loop replay)."""

    name: str
    kind: str
    description: str
    profile: str = "default"
    geometry_error: float = 0.0


SCENARIOS = {s.name: s for s in (
    Scenario("default", "loop", "closed loop, bringup/stack.yaml, the default hall"),
    Scenario("hard", "loop", "closed loop, the hard profile (bringup/stack_hard.yaml)", "hard"),
    Scenario("hard_geometry", "loop", "the hard profile with each true wheel scale in 1 ± 1 %"
             " (drawn per seed), calibration on", "hard", 0.01),
    Scenario("large", "large", f"the 1000-rod loop, open loop, {LARGE_DURATION_S:.0f} s, "
             "slam_offline"),
)}


@dataclass(frozen=True)
class Job:
    """One run: a scenario and a seed (or a bag), the overrides, where it may write."""

    scenario: str
    seed: int
    out_dir: str
    params: tuple[tuple[str, Any], ...] = ()
    bag: str | None = None
    fault: str | None = None

    @property
    def key(self) -> str:
        return f"{self.scenario}/{self.seed}" if self.bag is None else f"bag/{self.bag}"


def _row(job: Job, **values: Any) -> dict[str, Any]:
    base: dict[str, Any] = {"key": job.key, "scenario": job.scenario, "seed": job.seed,
                            "bag": job.bag, "params": dict(job.params), "status": "ok",
                            "failure": "", "targets_missed": []}
    base.update(values)
    return base


def _loop_row(job: Job, scenario: Scenario) -> dict[str, Any]:
    from bringup import closed_loop as cl

    setup = cl.seeded_setup(cl.load_setup(profile=scenario.profile, overrides=dict(job.params)),
                            job.seed, geometry_error=scenario.geometry_error)
    res = cl.run_closed_loop(setup)
    m = res.metrics
    lm, tr, sl, nees = m["landmarks"], m["tracking"], m["slam_pose"], m["nees"]
    g = setup.sim.true_geometry
    missed = list(m["targets_missed"])
    return _row(
        job, status="ok" if not missed else ("timeout" if res.status != "finished" else "missed"),
        targets_missed=missed, tracking_rmse_m=tr["rmse_m"], tracking_max_m=tr["max_m"],
        slam_ate_m=sl["rmse_m"], slam_max_m=sl["max_m"], slam_yaw_rmse_rad=sl["yaw_rmse_rad"],
        landmark_rmse_m=lm["rmse_m"], landmarks=lm["estimated"], mapped=lm["mapped"],
        passed=lm.get("passed_within_range"), duplicates=lm["duplicates"],
        spurious=lm["spurious"], on_clutter=lm.get("on_clutter", 0),
        mapped_exactly_once=lm.get("passed_mapped_exactly_once"),
        nees_mean=nees["mean"], nees_in_band_share=nees["in_band_share"],
        nees_series=nees["series"], nees_series_period_s=nees["series_period_s"],
        true_scales=[g.left_wheel_radius_scale, g.right_wheel_radius_scale,
                     g.wheel_separation_scale],
        slam_errors=sorted({c for _, level, c in m["loop"]["slam_health_changes"] if level >= 2}),
        tracker_statuses=m["loop"]["tracker_statuses"],
        calibration=m.get("odometry_calibration") or {}, sim_s=res.sim_s, cpu_s=res.cpu_s,
        wall_s=res.wall_s, x_real_time_per_cpu_s=res.x_real_time_per_cpu_s)


def _large_row(job: Job) -> dict[str, Any]:
    from agv_control.trajectories import make_trajectory
    from bench import bench_offline as bo
    from bench.replay import score_replay
    from bringup import closed_loop as cl

    c0, w0 = time.process_time(), time.perf_counter()
    start = make_trajectory("rounded_rectangle", **bo.LARGE_TRAJECTORY).start_pose()
    overrides = {**dict(job.params), "ekf_slam.initial_x_m": float(start[0]),
                 "ekf_slam.initial_y_m": float(start[1]),
                 "ekf_slam.initial_yaw_rad": float(start[2])}
    setup = cl.load_setup(overrides={k: v for k, v in overrides.items()
                                     if k.startswith(("ekf_slam.", "landmark_detector."))})
    world = bo.large_world(bo.LARGE_RODS, job.seed)
    with tempfile.TemporaryDirectory(dir=job.out_dir) as tmp:
        bag = Path(tmp) / "large.mcap"
        bo.write_synthetic_bag(bag, LARGE_DURATION_S, job.seed, rods=bo.LARGE_RODS)
        scored = score_replay(bag, Path(tmp) / "slam.mcap", setup.slam, setup.detector,
                              rods=np.asarray(world.rod_positions))  # type: ignore[attr-defined]
    scored.update(cpu_s=time.process_time() - c0, wall_s=time.perf_counter() - w0)
    return _row(job, **scored)


def _bag_row(job: Job) -> dict[str, Any]:
    from bench.replay import score_replay
    from bringup import closed_loop as cl

    assert job.bag is not None
    c0, w0 = time.process_time(), time.perf_counter()
    setup = cl.load_setup(overrides={k: v for k, v in job.params
                                     if k.startswith(("ekf_slam.", "landmark_detector."))})
    with tempfile.TemporaryDirectory(dir=job.out_dir) as tmp:
        scored = score_replay(Path(job.bag), Path(tmp) / "slam.mcap", setup.slam,
                              setup.detector)
    scored.update(cpu_s=time.process_time() - c0, wall_s=time.perf_counter() - w0)
    return _row(job, **scored)


def _inject(job: Job) -> None:
    """``--fault``: fail this run on purpose (the runner's failure handling)."""
    if job.fault == "raise":
        raise RuntimeError(f"injected fault in {job.key}")
    if job.fault in ("kill-once", "kill-always"):
        marker = Path(job.out_dir) / f".killed_{job.scenario}_{job.seed}"
        if job.fault == "kill-always" or not marker.exists():
            marker.touch()
            os.kill(os.getpid(), signal.SIGKILL)


def run_job(job: Job) -> dict[str, Any]:
    """One row (the Ray task; also the serial runner's). Raises on a failed run."""
    Path(job.out_dir).mkdir(parents=True, exist_ok=True)  # on another node of a cluster too
    attempt_file = Path(job.out_dir) / f".attempt_{job.key.replace('/', '_')}"
    attempt = int(attempt_file.read_text()) + 1 if attempt_file.exists() else 1
    attempt_file.write_text(str(attempt))
    _inject(job)
    if job.bag is not None:
        row = _bag_row(job)
    else:
        scenario = SCENARIOS[job.scenario]
        row = _loop_row(job, scenario) if scenario.kind == "loop" else _large_row(job)
    row["attempt"] = attempt
    row["worker_pid"] = os.getpid()
    return row


def deterministic(row: Mapping[str, Any]) -> dict[str, Any]:
    """A row without the fields that vary between identical runs (:data:`VOLATILE`)."""
    return {k: v for k, v in row.items() if k not in VOLATILE}


# --- summary -----------------------------------------------------------------------------------
def _stats(vals: Sequence[float | None]) -> tuple[float, float, float]:
    v = np.asarray([x for x in vals if x is not None and math.isfinite(x)], dtype=float)
    if not v.size:
        return math.nan, math.nan, math.nan
    return float(np.median(v)), float(np.percentile(v, 95)), float(v.max())


def _passes(row: Mapping[str, Any], column: str) -> bool:
    from bringup.metrics import TARGETS

    limit = {"tracking_rmse_m": TARGETS["tracking_rmse_m"], "tracking_max_m":
             TARGETS["tracking_max_m"], "slam_ate_m": TARGETS["slam_rmse_m"],
             "landmark_rmse_m": TARGETS["landmark_rmse_m"]}[column]
    v = row.get(column)
    return v is not None and math.isfinite(v) and v <= limit


def summarize(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per scenario: runs, failures, median/p95/max of each metric, pass rates."""
    out: dict[str, dict[str, Any]] = {}
    for name in dict.fromkeys(r["scenario"] for r in rows):
        rs = [r for r in rows if r["scenario"] == name]
        ran = [r for r in rs if r["status"] in ("ok", "missed", "timeout")]
        s: dict[str, Any] = {"runs": len(rs), "failed": len(rs) - len(ran),
                             "failures": sorted({r["failure"] for r in rs if r["failure"]})}
        for col in ("tracking_rmse_m", "tracking_max_m", "slam_ate_m", "landmark_rmse_m",
                    "nees_mean", "cpu_s"):
            s[col] = _stats([r.get(col) for r in ran])
        s["spurious_runs"] = sum(1 for r in ran if (r.get("spurious") or 0) > 0)
        s["clutter_runs"] = sum(1 for r in ran if (r.get("on_clutter") or 0) > 0)
        judged = [r for r in ran if r.get("mapped_exactly_once") is not None]
        s["map_ok_runs"] = (sum(1 for r in judged if r["mapped_exactly_once"])
                            if judged else None)
        s["pass"] = {col: sum(_passes(r, col) for r in ran) for col, _ in TARGET_COLUMNS}
        loops = [r for r in ran if r.get("tracking_rmse_m") is not None]
        s["all_targets"] = sum(1 for r in loops if r["status"] == "ok") if loops else None
        s["slam_error_runs"] = sum(1 for r in ran if r.get("slam_errors"))
        # no scenario kidnaps the robot: a run whose monitor said "lost" is a false lost
        s["lost_runs"] = sum(1 for r in ran if "lost" in (r.get("slam_errors") or ()))
        out[name] = s
    return out


def _cm(v: float) -> str:
    return "–" if not math.isfinite(v) else f"{100 * v:.2f}"


def format_summary(summ: Mapping[str, Mapping[str, Any]]) -> str:
    """Two markdown tables: the metrics' distributions, and the targets' pass rates."""
    lines = ["| scenario | runs | tracking RMSE cm (median / p95 / max) | tracking max cm | "
             "SLAM ATE cm | landmark RMSE cm | mean NEES (3 dof) | CPU s per run |",
             "|---|---|---|---|---|---|---|---|"]
    for name, s in summ.items():
        cells = [" / ".join(_cm(x) for x in s[c]) for c in
                 ("tracking_rmse_m", "tracking_max_m", "slam_ate_m", "landmark_rmse_m")]
        nees = " / ".join("–" if not math.isfinite(x) else f"{x:.2f}" for x in s["nees_mean"])
        cpu = " / ".join("–" if not math.isfinite(x) else f"{x:.1f}" for x in s["cpu_s"])
        lines.append(f"| {name} | {s['runs']} | " + " | ".join(cells) + f" | {nees} | {cpu} |")
    lines += ["", "| scenario | " + " | ".join(t for _, t in TARGET_COLUMNS)
              + " | rods mapped once | no spurious | no clutter | all demo targets "
              "| runs with /slam/status ERROR | of them declared lost (false) | failed |",
              "|---|" + "---|" * (len(TARGET_COLUMNS) + 7)]
    for name, s in summ.items():
        n = s["runs"] - s["failed"]
        ran = max(n, 1)
        pct = [f"{s['pass'][c]}/{n} ({100 * s['pass'][c] / ran:.0f} %)"
               if math.isfinite(s[c][0]) else "–" for c, _ in TARGET_COLUMNS]
        lines.append(f"| {name} | " + " | ".join(pct)
                     + (" | –" if s["map_ok_runs"] is None else f" | {s['map_ok_runs']}/{n}")
                     + f" | {n - s['spurious_runs']}/{n} | "
                     f"{n - s['clutter_runs']}/{n} | "
                     + ("–" if s["all_targets"] is None else f"{s['all_targets']}/{n}")
                     + f" | {s['slam_error_runs']} | {s.get('lost_runs', 0)} | {s['failed']} |")
    return "\n".join(lines)


def save_figures(rows: Sequence[Mapping[str, Any]], out: Path) -> list[Path]:
    """``distributions.png`` (ATE and tracking RMSE per scenario) and ``nees.png`` (the
    average NEES over time across the runs of each closed-loop scenario, with the 95 % χ²
    band of that many runs: [χ²_{3N}(0.025), χ²_{3N}(0.975)] / N)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.stats import chi2

    names = list(dict.fromkeys(r["scenario"] for r in rows))
    paths = []
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, col, title in ((axes[0], "slam_ate_m", "SLAM pose error (ATE) [cm]"),
                           (axes[1], "tracking_rmse_m", "tracking RMSE [cm]")):
        data = [[100 * r[col] for r in rows if r["scenario"] == n and r.get(col) is not None]
                for n in names]
        shown = [(n, d) for n, d in zip(names, data, strict=True) if d]
        if shown:
            ax.boxplot([d for _, d in shown], showfliers=True)
            ax.set_xticks(range(1, len(shown) + 1), [f"{n}\n(n={len(d)})" for n, d in shown])
        ax.axhline(3.0, color="tab:red", ls="--", lw=1, label="demo target 3 cm")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    p = out / "distributions.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    loop_names = [n for n in names if any(r["scenario"] == n and r.get("nees_series")
                                          for r in rows)]
    if loop_names:
        fig, axes = plt.subplots(len(loop_names), 1, figsize=(9, 2.8 * len(loop_names)),
                                 squeeze=False)
        for ax, n in zip(axes[:, 0], loop_names, strict=True):
            series = [r["nees_series"] for r in rows if r["scenario"] == n and r.get("nees_series")]
            period = next(r["nees_series_period_s"] for r in rows
                          if r["scenario"] == n and r.get("nees_series"))
            length = min(len(s) for s in series)
            arr = np.array([[np.nan if v is None else v for v in s[:length]] for s in series],
                           dtype=float)
            k = np.sum(np.isfinite(arr), axis=0)
            mean = np.nanmean(arr, axis=0)
            t = np.arange(length) * period
            lo = chi2.ppf(0.025, 3 * k) / np.maximum(k, 1)
            hi = chi2.ppf(0.975, 3 * k) / np.maximum(k, 1)
            ax.fill_between(t, lo, hi, color="tab:green", alpha=0.25,
                            label=f"95 % band, {len(series)} runs")
            ax.plot(t, mean, color="tab:blue", lw=1.2, label="average NEES (x, y, θ)")
            ax.axhline(3.0, color="k", lw=0.8, ls=":")
            ax.set_yscale("log")
            ax.set_ylabel(n)
            ax.grid(alpha=0.3)
            ax.legend(loc="upper right", fontsize=8)
        axes[-1, 0].set_xlabel("time [s] (1 s bins)")
        fig.suptitle("Pose NEES averaged over the runs (consistent filter: inside the band)")
        fig.tight_layout()
        p = out / "nees.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


# --- the runner ----------------------------------------------------------------------------------
class Progress:
    """A progress bar on stderr (a line per 10 % when it is not a terminal)."""

    def __init__(self, total: int, done: int) -> None:
        self.total, self.done, self.failed = total, done, 0
        self.t0 = time.monotonic()
        self._tty = sys.stderr.isatty()
        self._last_decile = -1
        self._started = done

    def step(self, failed: bool) -> None:
        self.done += 1
        self.failed += int(failed)
        frac = self.done / max(self.total, 1)
        el = time.monotonic() - self.t0
        rate = (self.done - self._started) / el if el > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else math.nan
        bar = "#" * round(30 * frac) + "-" * (30 - round(30 * frac))
        text = (f"[{bar}] {self.done}/{self.total} runs, {self.failed} failed, "
                f"{el:.0f} s, ETA {eta:.0f} s")
        if self._tty:
            print("\r" + text, end="" if self.done < self.total else "\n", file=sys.stderr,
                  flush=True)
        elif int(10 * frac) != self._last_decile or self.done == self.total:
            self._last_decile = int(10 * frac)
            print(text, file=sys.stderr, flush=True)


def parse_params(items: Iterable[str]) -> tuple[tuple[str, Any], ...]:
    """``NODE.PARAM=VALUE`` items → pairs (YAML-typed values)."""
    import yaml

    out = []
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ValueError(f"--param {item!r}: expected NODE.PARAM=VALUE")
        out.append((key.strip(), yaml.safe_load(value)))
    return tuple(out)


def make_jobs(args: argparse.Namespace, out: Path) -> list[Job]:
    """The runs of a sweep; raises ValueError (naming it) for an unknown scenario,
    parameter or fault, a missing bag."""
    from bringup import closed_loop as cl

    counts: dict[str, int] = {}
    for item in (x.strip() for x in (args.scenarios or "").split(",")):
        if not item:
            continue
        n, colon, count = item.partition(":")
        if n not in SCENARIOS:
            raise ValueError(f"unknown scenario {n!r} (known: {', '.join(SCENARIOS)})")
        if colon and not (count.isdigit() and int(count) >= 0):
            raise ValueError(f"--scenarios {item!r}: the seed count after ':' must be >= 0")
        counts[n] = int(count) if colon else args.seeds
    names = list(counts)
    params = parse_params(args.param)
    for prof in {SCENARIOS[n].profile for n in names} or {"default"}:
        cl.load_setup(profile=prof, overrides=dict(params))  # ConfigError names a bad one
    faults: dict[tuple[str, int], str] = {}
    for f in args.fault:
        scen, _, rest = f.partition(":")
        seed_s, _, kind = rest.partition(":")
        if kind not in FAULT_KINDS or not seed_s.lstrip("-").isdigit():
            raise ValueError(f"--fault {f!r}: expected SCENARIO:SEED:{'|'.join(FAULT_KINDS)}")
        if args.serial and kind != "raise":
            raise ValueError(f"--fault {f!r}: a killed worker needs Ray (not --serial)")
        faults[(scen, int(seed_s))] = kind
    jobs = [Job(n, s, str(out), params, fault=faults.get((n, s))) for n in names
            for s in range(args.seed_start, args.seed_start + counts[n])]
    for i, bag in enumerate(args.bags):
        if not Path(bag).exists():
            raise ValueError(f"--bags: no such file {bag}")
        jobs.append(Job("bag", i, str(out), params, bag=str(Path(bag).resolve()),
                        fault=faults.get(("bag", i))))
    return jobs


def failure_row(job: Job, failure: Failure) -> dict[str, Any]:
    return _row(job, status=failure.kind, failure=failure.text)


def run_sweep(jobs: Sequence[Job], out: Path, *, resume: bool = False, serial: bool = False,
              address: str | None = None, workers: int | None = None) -> list[dict[str, Any]]:
    """Run what ``OUT/rows.jsonl`` does not have yet (everything unless ``resume``),
    appending each row as it finishes; returns every row of the file for these jobs."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / ROWS_FILE
    if not resume and path.exists():
        path.unlink()
    for stale in out.glob(".attempt_*"):
        stale.unlink()
    params = {j.key: json_safe(dict(j.params)) for j in jobs}
    # a row is reused only for the same run: the same key and the same parameters
    have = {r["key"] for r in read_rows(path) if r.get("params", {}) == params.get(r["key"])}
    todo = [j for j in jobs if j.key not in have]
    progress = Progress(len(jobs), len(jobs) - len(todo))
    if todo:
        print(f"sweep: {len(todo)} runs to do ({len(jobs) - len(todo)} already in {path}), "
              f"{'serially' if serial else 'on Ray'}", file=sys.stderr, flush=True)
    for job, outcome in fan_out(run_job, todo, serial=serial, address=address,
                                workers=workers):
        row = failure_row(job, outcome) if isinstance(outcome, Failure) else outcome
        append_row(path, row)
        progress.step(row["status"] in ("error", "worker_died"))
    latest = {r["key"]: r for r in read_rows(path) if r["key"] in params}  # the last row of a key
    return [latest[j.key] for j in jobs if j.key in latest]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m bench.sweep",
                                 description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n\n".join(__doc__.split("\n\n")[2:4]))
    ap.add_argument("--scenarios", default="default,hard",
                    help="comma-separated: " + ", ".join(SCENARIOS) + "; NAME:N runs N seeds of "
                    "that one (default: default,hard)")
    ap.add_argument("--seeds", type=int, default=50, help="seeds per scenario (default 50)")
    ap.add_argument("--seed-start", type=int, default=0, help="first seed (default 0)")
    ap.add_argument("--bags", nargs="*", default=[], help="bags to replay and score, a row each")
    ap.add_argument("--param", action="append", default=[], metavar="NODE.PARAM=VALUE",
                    help="a node parameter for every run (repeatable)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    ap.add_argument("--resume", action="store_true",
                    help="keep OUT/rows.jsonl and run only the missing rows")
    ap.add_argument("--serial", action="store_true", help="run in this process, no Ray")
    ap.add_argument("--workers", type=int, default=None,
                    help="CPUs of the local Ray cluster (default: every core)")
    ap.add_argument("--address", default=None,
                    help="join a running Ray cluster (default: $RAY_ADDRESS, else a local one)")
    ap.add_argument("--report", type=Path, default=None,
                    help="also write the summary as a results page (docs/results/sweep.md)")
    ap.add_argument("--fault", action="append", default=[], metavar="SCENARIO:SEED:KIND",
                    help="inject a failure into one run: " + ", ".join(FAULT_KINDS))
    return ap


def write_report(path: Path, summ: Mapping[str, Any], args: argparse.Namespace, wall_s: float,
                 rows: Sequence[Mapping[str, Any]], figures: Sequence[Path]) -> None:
    from bench.results_page import write_page

    cpu = sum(r.get("cpu_s") or 0.0 for r in rows)
    rel = [os.path.relpath(f, path.parent) for f in figures]
    body = "\n".join([
        f"{len(rows)} runs; this invocation {wall_s:.0f} s wall, {cpu:.0f} CPU-s in the runs "
        f"({'serial' if args.serial else 'Ray'}{', resumed' if args.resume else ''}). Scenarios: "
        + "; ".join(f"`{n}`: {SCENARIOS[n].description}" if n in SCENARIOS else f"`{n}`: "
                    "recorded bags, slam_offline" for n in summ) + ".",
        "A closed-loop run is one trajectory of the in-process loop (bringup/closed_loop.py);"
        " its SLAM ATE is the RMS pose error in the map frame (anchored at the known start, "
        "no alignment); targets are those of `make demo` (bringup/metrics.py).",
        "",
        format_summary(summ),
        "",
        *(f"![{Path(f).stem}]({r})" for f, r in zip(figures, rel, strict=True)),
    ])
    write_page(path, "Monte Carlo sweep", "make sweep", body)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = args.out.resolve()
    try:
        if args.seeds < 0:
            raise ValueError(f"--seeds must be >= 0, got {args.seeds}")
        out.mkdir(parents=True, exist_ok=True)
        jobs = make_jobs(args, out)
        if not jobs:
            raise ValueError("nothing to run: give --scenarios or --bags")
    except (ValueError, OSError) as exc:  # ConfigError is a ValueError
        print(f"sweep: error: {exc}", file=sys.stderr)
        return EXIT_BAD_OPTIONS
    w0 = time.perf_counter()
    try:
        rows = run_sweep(jobs, out, resume=args.resume, serial=args.serial,
                         address=args.address, workers=args.workers)
    finally:
        shutdown()
    wall = time.perf_counter() - w0
    summ = summarize(rows)
    table = format_summary(summ)
    print(table)
    (out / "summary.json").write_text(json.dumps(json_safe(summ), indent=2) + "\n",
                                      encoding="utf-8")
    figures = save_figures(rows, out)
    report_figs = figures
    if args.report is not None:
        fig_dir = args.report.parent / "figures"
        fig_dir.mkdir(parents=True, exist_ok=True)
        report_figs = []
        for f in figures:
            dst = fig_dir / f"sweep_{f.name}"
            dst.write_bytes(f.read_bytes())
            report_figs.append(dst)
        write_report(args.report, summ, args, wall, rows, report_figs)
    write_report(out / "summary.md", summ, args, wall, rows, figures)
    print(f"-> {out / ROWS_FILE}, {out / 'summary.md'}, "
          + ", ".join(str(f) for f in figures)
          + (f", {args.report}" if args.report else ""))
    failed = [r for r in rows if r["status"] in ("error", "worker_died")]
    for r in failed:
        print(f"sweep: {r['key']}: {r['status']}: {r['failure']}", file=sys.stderr)
    return EXIT_FAILED if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
