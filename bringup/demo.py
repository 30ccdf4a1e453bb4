"""``make demo``: the whole stack over DDS, one trajectory to its end, then figure + metrics.

    python bringup/demo.py [--profile default|hard] [--trajectory rounded_rectangle]
        [--world FILE] [--params-file bringup/stack.yaml] [--pose-source slam|ground_truth]
        [--rate 1.5] [--output out/demo] [--domain-id N] [--no-check]

Brings up record, agv_sim, landmark_detector, ekf_slam and backstepping_tracker as separate
processes (bringup/supervisor.py), each as ``ros2 run`` would, with one parameters YAML.
The simulator drives /clock at ``--rate`` × real time; every other node uses sim time.
The run is over when the tracker's reference has reached the trajectory's end pose (the
duration comes from ``agv_control.trajectories`` with the tracker's own parameters) plus
one more second of sim time; then the stack is stopped (the recorder last) and
bringup/report.py turns ``<output>/demo.mcap`` into figure.png and metrics.json.
``--profile hard`` merges bringup/stack_hard.yaml over the params file into
``<output>/stack.yaml`` and drives the hard hall (bringup/profiles.py).

Exit codes: 0 done and within the accuracy targets, 1 the stack failed (the message names
the node or topic), 2 bad options or a bad parameters file, 3 targets missed
(unless --no-check), 130 interrupted.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

if not __package__:  # `python bringup/demo.py`: the repo root makes `bringup` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bringup import profiles  # noqa: E402
from bringup import supervisor as sv  # noqa: E402

EXIT_BAD_OPTIONS = 2
#: Topics that must carry data once the whole stack is up.
FLOW_TOPICS = ("/clock", "/scan", "/joint_states", "/ground_truth", "/landmarks", "/slam/odom",
               "/cmd_vel", "/reference_pose")
TAIL_S = 1.0  # sim seconds recorded after the trajectory's end


@dataclass(frozen=True)
class Plan:
    """What the demo runs: node specs with their overrides, and the trajectory's end."""

    specs: list[sv.NodeSpec]
    duration_s: float  # trajectory duration [s] (sim time)
    start_pose: tuple[float, float, float]
    end_pose: tuple[float, float, float]
    bag: Path
    trajectory: str = "rounded_rectangle"


def make_plan(args: argparse.Namespace, stack: dict[str, dict[str, Any]]) -> Plan:
    """Node specs with the command-line overrides; initial poses = the trajectory's start."""
    from agv_control.trajectories import trajectory_from_parameters

    tracker_params = dict(stack.get("backstepping_tracker", {}))
    if args.trajectory:
        tracker_params["trajectory"] = args.trajectory
    traj = trajectory_from_parameters(tracker_params)
    start = tuple(float(v) for v in traj.start_pose())
    end = tuple(float(v) for v in traj.sample(traj.duration_s).pose)
    out = Path(args.output)
    bag = out / "demo.mcap"
    initial = {"initial_x_m": start[0], "initial_y_m": start[1], "initial_yaw_rad": start[2]}
    overrides: dict[str, dict[str, Any]] = {
        "record": {"output": str(bag.resolve())},
        "agv_sim": {**initial, "real_time_factor": float(args.rate),
                    **({} if getattr(args, "seed", None) is None else {"seed": int(args.seed)})},
        "ekf_slam": dict(initial),
        "backstepping_tracker": {},
    }
    if args.trajectory:
        overrides["backstepping_tracker"]["trajectory"] = args.trajectory
    if args.world:
        overrides["agv_sim"]["world_file"] = str(Path(args.world).resolve())
    if args.pose_source == "ground_truth":
        overrides["backstepping_tracker"]["pose_topic"] = "ground_truth"
    specs = [replace(s, params={**s.params, **overrides.get(s.name, {})})
             for s in sv.default_stack()]
    if not getattr(args, "no_live_view", False):
        specs.append(sv.NodeSpec("live_view", "agv_hw_sim", "live_view",
                                 params={"port": int(getattr(args, "live_view_port", 8765))}))
    return Plan(specs, float(traj.duration_s), start, end, bag,  # type: ignore[arg-type]
                str(tracker_params.get("trajectory", "rounded_rectangle")))


class TrajectoryEnd:
    """Decides from /reference_pose and /clock when the trajectory is over.

    Over = the reference sits at the trajectory's end pose after at least 90 % of its
    duration since the first reference (the tracker pauses trajectory time on a stale
    pose, never skips ahead), and ``tail_s`` more sim time has passed.
    """

    def __init__(self, end_pose: Sequence[float], duration_s: float, tail_s: float = TAIL_S,
                 tol_m: float = 2e-3, tol_rad: float = 2e-3) -> None:
        self.end_pose = tuple(float(v) for v in end_pose)
        self.duration_s = duration_s
        self.tail_s = tail_s
        self.tol_m, self.tol_rad = tol_m, tol_rad
        self._lock = threading.Lock()
        self.first_ref_s: float | None = None
        self.end_reached_s: float | None = None
        self.clock_s: float = 0.0

    def on_reference(self, t_s: float, pose: Sequence[float]) -> None:
        x, y, yaw = (float(v) for v in pose)
        ex, ey, eyaw = self.end_pose
        dyaw = math.atan2(math.sin(yaw - eyaw), math.cos(yaw - eyaw))
        with self._lock:
            if self.first_ref_s is None:
                self.first_ref_s = t_s
            at_end = math.hypot(x - ex, y - ey) <= self.tol_m and abs(dyaw) <= self.tol_rad
            late = t_s - self.first_ref_s >= 0.9 * self.duration_s
            if at_end and late and self.end_reached_s is None:
                self.end_reached_s = t_s
            self.clock_s = max(self.clock_s, t_s)

    def on_clock(self, t_s: float) -> None:
        with self._lock:
            self.clock_s = max(self.clock_s, t_s)

    def done(self) -> bool:
        with self._lock:
            return self.end_reached_s is not None and self.clock_s >= self.end_reached_s + self.tail_s

    def progress(self) -> str:
        with self._lock:
            if self.first_ref_s is None:
                return "waiting for the first reference"
            return (f"sim time {self.clock_s - self.first_ref_s:.1f} s since the first reference "
                    f"(trajectory {self.duration_s:.1f} s + pauses)")


def run_stack(plan: Plan, args: argparse.Namespace, params_file: Path) -> float:
    """Bring the stack up, run the trajectory to its end, stop; returns the wall time [s]."""
    from geometry_msgs.msg import PoseStamped
    from rosgraph_msgs.msg import Clock

    from agv_msgs_py.conversions import pose_to_pose2d, stamp_to_sec

    end = TrajectoryEnd(plan.end_pose, plan.duration_s)
    t0 = time.monotonic()
    with sv.reserved_domain(args.domain_id) as did, sv.Supervisor(
            plan.specs, domain_id=did, log_dir=Path(args.output) / "logs",
            params_file=params_file, start_timeout_s=args.start_timeout) as sup:
        print(f"[demo] ROS_DOMAIN_ID={did} ROS_AUTOMATIC_DISCOVERY_RANGE="
              f"{os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')}; trajectory "
              f"{plan.duration_s:.1f} s of sim time at {args.rate:g}x; logs in "
              f"{Path(args.output) / 'logs'}", flush=True)
        probe = sup.probe
        assert probe is not None
        probe.watch("/reference_pose", PoseStamped, lambda m: end.on_reference(
            stamp_to_sec(m.header.stamp), pose_to_pose2d(m.pose)))
        probe.watch("/clock", Clock, lambda m: end.on_clock(stamp_to_sec(m.clock)))
        sup.start()
        sup.wait_for_data(FLOW_TOPICS, timeout_s=args.start_timeout, what="data flow")
        print(f"[demo] stack up and data flowing after {time.monotonic() - t0:.1f} s wall",
              flush=True)
        if any(s.name == "live_view" for s in plan.specs):
            port = args.live_view_port or "<port in logs/live_view.log>"
            print(f"[demo] live view: ws://127.0.0.1:{port} (Foxglove: Open connection -> "
                  "Foxglove WebSocket; layout docs/foxglove_layout.json)", flush=True)
        budget = args.timeout or (2.0 * plan.duration_s / args.rate + 60.0)
        next_note = [time.monotonic() + 10.0]

        def done_with_progress() -> bool:
            if time.monotonic() >= next_note[0]:
                print(f"[demo] {end.progress()}", flush=True)
                next_note[0] += 10.0
            return end.done()

        sup.wait_until(done_with_progress, budget, "trajectory end",
                       missing=lambda: [(f"/reference_pose at the trajectory's end pose "
                                        f"({end.progress()})")])
        print(f"[demo] trajectory finished; {TAIL_S:g} s more recorded; stopping", flush=True)
        sup.stop()
        bad = sup.unclean_stops()
        if bad:
            raise sv.StackError("nodes did not stop cleanly on SIGINT: " + ", ".join(bad))
    return time.monotonic() - t0


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("\n\n", 2)[2])
    ap.add_argument("--profile", choices=sorted(profiles.PROFILES), default="default",
                    help="; ".join(f"{p.name}: {p.description}"
                                   for p in profiles.PROFILES.values()).replace("%", "%%"))
    ap.add_argument("--trajectory", default=None,
                    help="line | circle | figure_eight | rounded_rectangle | waypoints "
                         "(default: the params file's, the demo loop)")
    ap.add_argument("--world", default=None,
                    help="world YAML (default: the profile's, the built-in hall for default)")
    ap.add_argument("--params-file", default=str(sv.DEFAULT_PARAMS_FILE),
                    help="stack parameters YAML, one section per node")
    ap.add_argument("--pose-source", choices=("slam", "ground_truth"), default="slam",
                    help="what the tracker follows: /slam/odom or /ground_truth")
    ap.add_argument("--rate", type=float, default=1.5, help="real_time_factor of the sim")
    ap.add_argument("--output", default="out/demo", help="output folder")
    ap.add_argument("--live-view-port", type=int, default=8765,
                    help="port of the Foxglove live view on 127.0.0.1 (0: any free port)")
    ap.add_argument("--no-live-view", action="store_true", help="run without the live view")
    ap.add_argument("--seed", type=int, default=None,
                    help="agv_sim's noise seed (default: the params file's)")
    ap.add_argument("--domain-id", type=int, default=None,
                    help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else one reserved)")
    ap.add_argument("--start-timeout", type=float, default=60.0,
                    help="wall seconds for each node to come up and for data to flow")
    ap.add_argument("--timeout", type=float, default=None,
                    help="wall seconds for the trajectory (default 2 x duration / rate + 60)")
    ap.add_argument("--no-check", action="store_true",
                    help="exit 0 even when an accuracy target is missed")
    ap.add_argument("--results", default=None, metavar="DIR",
                    help="also write DIR/demo.md (the targets table, with date and machine), "
                    "DIR/demo_metrics.json and DIR/figures/demo_figure.png "
                    "(make demo-results: docs/results)")
    return ap.parse_args(argv)


def write_results(results_dir: Path, output: Path, title: str) -> Path:
    """Copy one run's metrics.json and figure.png under ``results_dir`` and write its page."""
    import json
    import shutil

    from bench.results_page import write_page
    from bringup.report import results_table

    m = json.loads((output / "metrics.json").read_text(encoding="utf-8"))
    (results_dir / "figures").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(output / "metrics.json", results_dir / "demo_metrics.json")
    shutil.copyfile(output / "figure.png", results_dir / "figures" / "demo_figure.png")
    body = (f"One run: {title}; errors after the first {m['tracking']['skip_s']:g} s of the "
            f"trajectory, {m['sim_time_s']:.1f} s of sim time in {m['wall_time_s']:.1f} s wall. "
            "All metrics: [demo_metrics.json](demo_metrics.json); the spread over seeds: "
            "[sweep.md](sweep.md).\n\n" + results_table(m)
            + "\n\n![make demo figure](figures/demo_figure.png)\n")
    return write_page(results_dir / "demo.md", "make demo", "make demo-results", body)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        profile = profiles.PROFILES[args.profile]
        if args.world is None and profile.world is not None:
            args.world = str(profile.world)
        params_file = profiles.write_profile_params(
            profile, Path(args.params_file).resolve(),
            Path(args.output).resolve() / "stack.yaml").resolve()
        if not args.rate > 0.0:
            raise ValueError(f"--rate must be > 0, got {args.rate}")
        if args.world and not Path(args.world).is_file():
            raise ValueError(f"--world {args.world}: no such file")
        plan = make_plan(args, sv.load_stack(params_file))
    except (OSError, ValueError, TypeError) as exc:  # ConfigError etc. are ValueErrors
        print(f"[demo] {exc}", file=sys.stderr)
        return EXIT_BAD_OPTIONS
    Path(args.output).mkdir(parents=True, exist_ok=True)
    if plan.bag.exists():
        plan.bag.unlink()
    try:
        with sv.sigterm_as_interrupt():
            wall_s = run_stack(plan, args, params_file)
    except KeyboardInterrupt:
        print("[demo] interrupted: every node stopped", file=sys.stderr)
        return sv.EXIT_INTERRUPTED
    except sv.StackError as exc:
        print(f"[demo] FAILED: {exc}", file=sys.stderr)
        return sv.EXIT_FAILED
    print(f"[demo] run took {wall_s:.1f} s wall; bag {plan.bag}", flush=True)

    from bringup import report

    title = (f"{plan.trajectory}, pose source {args.pose_source}, {args.rate:g}x real time, "
             f"profile {args.profile}")
    rargs = [str(plan.bag), "--out", args.output, "--params-file", str(params_file),
             "--wall-time", f"{wall_s:.2f}", "--title", f"make demo: {title}"]
    if args.world:
        rargs += ["--world", args.world]
    if not args.no_check:
        rargs.append("--check")
    rc = report.main(rargs)
    if args.results and rc in (0, report.EXIT_TARGETS_MISSED):
        page = write_results(Path(args.results), Path(args.output), title)
        print(f"[demo] wrote {page}", flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
