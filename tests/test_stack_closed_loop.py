"""The whole stack in closed loop with SLAM over DDS: the ``make demo`` bringup (separate node
processes, the recorder, the report) drives a compact lap of the demo hall and meets the demo's
targets. The accuracy over
seeds and trajectories (the figure eight, the hard profile) is asserted in process by
tests/test_closed_loop.py; this test is the wiring of the real processes.

Design notes: ``docs/design.md`` (tests/test_stack_closed_loop.py).
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from bench import soak
from bringup import demo, report
from bringup import metrics as mt
from bringup import supervisor as sv

REPO_ROOT = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.integration, pytest.mark.slow]

#: Sim seconds per wall second: real time. The whole stack with the recorder takes ~1.3 cores
#: at 2x and ~1 core at the demo's 1.5x (the CPU table this test prints), so on a 2-core
#: machine with other work the nodes fall behind: ekf_slam publishes /slam/odom late, the
#: tracker slows the loop and, past its 0.5 s (sim) pose_timeout, stops the AGV beyond its
#: paused reference — a safety stop, measured as up to 10-16 cm of "tracking error" (at 2x
#: and 1.5x with 0.6 of a core busy elsewhere). At 1x the stack needs ~0.7 of a core.
RATE = 1.0
START_TIMEOUT_S = 60.0  # wall: each node up and data flowing, on a loaded machine

#: The demo's rounded rectangle made 6 m × 4 m (32 s instead of 70 s at 0.5 m/s): every rod of
#: the default hall still within 8 m and in view of its path, so the whole bringup, SLAM in
#: the loop, is exercised in half the time (the full lap over seeds: tests/test_closed_loop.py).
CASES = {"compact_loop": {"length_m": 6.0, "width_m": 4.0}}
#: Rods the AGV passes within 8 m (in view, not occluded) on each trajectory of the default
#: world — computed from the reference path with bringup/metrics.rods_in_view.
MIN_RODS_PASSED = {"compact_loop": 16}


class ChildCpu:
    """Samples utime + stime of this process's children from /proc/<pid>/stat."""

    def __init__(self, period_s: float = 1.0) -> None:
        self.tck = os.sysconf("SC_CLK_TCK")
        self.period_s = period_s
        self.first: dict[int, tuple[float, float]] = {}  # pid -> (t, cpu s)
        self.last: dict[int, tuple[float, float]] = {}
        self.names: dict[int, str] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> ChildCpu:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _children(self) -> list[int]:
        me = os.getpid()
        out = []
        for d in os.listdir("/proc"):
            if not d.isdigit():
                continue
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == me:  # field 4: ppid
                out.append(int(d))
        return out

    def _name(self, pid: int) -> str:
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            return str(pid)
        for a in argv:
            if a.startswith(b"__node:="):
                return a.decode()[len("__node:="):]
        return Path(argv[0].decode()).name if argv and argv[0] else str(pid)

    def sample(self) -> None:
        now = time.monotonic()
        for pid in [os.getpid(), *self._children()]:
            try:
                f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            cpu = (int(f[11]) + int(f[12])) / self.tck  # fields 14, 15: utime, stime
            if pid not in self.first:
                self.first[pid] = (now, cpu)
                self.names[pid] = "test process" if pid == os.getpid() else self._name(pid)
            self.last[pid] = (now, cpu)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.sample()
            self._stop.wait(self.period_s)

    def table(self) -> dict[str, float]:
        """Mean CPU per process over its sampled lifetime [% of one core]."""
        out = {}
        for pid, (t0, c0) in self.first.items():
            t1, c1 = self.last[pid]
            if t1 - t0 >= 2.0:
                out[self.names[pid]] = round(100.0 * (c1 - c0) / (t1 - t0), 1)
        return out


def stack_file(tmp_path: Path, tracker: dict[str, Any]) -> Path:
    """bringup/stack.yaml, the tracker section updated with ``tracker`` (none: as shipped)."""
    if not tracker:
        return sv.DEFAULT_PARAMS_FILE
    doc = yaml.safe_load(sv.DEFAULT_PARAMS_FILE.read_text(encoding="utf-8"))
    doc["/**/backstepping_tracker"]["ros__parameters"].update(tracker)
    path = tmp_path / "stack.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return path


def odom_frames(bag: Path, n: int = 20) -> set[tuple[str, str]]:
    """(frame_id, child_frame_id) of the first ``n`` recorded /slam/odom messages."""
    from agv_msgs_py.mcap_io import deserialize, read_messages

    frames = set()
    for i, bm in enumerate(read_messages(bag, ["/slam/odom"])):
        m = deserialize(bm)
        frames.add((m.header.frame_id, m.child_frame_id))
        if i + 1 >= n:
            break
    return frames


@pytest.mark.parametrize("case", list(CASES))
def test_closed_loop_with_slam_meets_the_targets(case: str, ros_domain: int,
                                                 tmp_path: Path) -> None:
    params_file = stack_file(tmp_path, CASES[case])
    args = demo.parse_args(["--params-file", str(params_file), "--rate", str(RATE),
                            "--output", str(tmp_path), "--domain-id", str(ros_domain),
                            "--start-timeout", str(START_TIMEOUT_S), "--live-view-port", "0"])
    stack = sv.load_stack(params_file)
    plan = demo.make_plan(args, stack)
    assert [s.name for s in plan.specs] == [s.name for s in sv.default_stack()] + ["live_view"]
    try:
        with ChildCpu() as cpu:
            wall_s = demo.run_stack(plan, args, params_file)
    finally:
        for log in sorted((tmp_path / "logs").glob("*.log")):
            tail = log.read_text(errors="replace").splitlines()[-6:]
            print(f"----- {log.name} (tail) -----\n" + "\n".join(tail))

    run = report.load_run(plan.bag)
    from agv_hw_sim.world import default_world

    world = default_world()
    m = report.compute_metrics(run, np.asarray(world.rod_positions),
                               np.asarray(world.segments),
                               report.SensorSetup.from_params_file(str(params_file)))
    sim_s = float(run.reference.t[-1] - run.reference.t[0])
    gaps = {t: float(np.max(np.diff(np.unique(x)))) for t, x in
            (("/slam/odom", run.slam.t), ("/ground_truth", run.ground_truth.t))}
    track = mt.tracking_errors(run.reference.t, run.reference.poses, run.ground_truth.t,
                               run.ground_truth.poses)
    t_max = float(track.t[np.nanargmax(track.position_m)] - run.reference.t[0])
    stale = (tmp_path / "logs" / "backstepping_tracker.log").read_text().count("stale_pose")
    table = cpu.table()
    (tmp_path / "cpu.json").write_text(json.dumps({"rate": RATE, "wall_s": wall_s,
                                                   "cpu_percent": table}, indent=2))
    missed_m = float(np.hypot(*(run.reference.poses[0, :2] - np.asarray(plan.start_pose[:2]))))
    print(f"\n[{case}] {RATE:g}x, wall {wall_s:.1f} s; /reference_pose recorded over {sim_s:.1f} s "
          f"of sim time for a {plan.duration_s:.1f} s trajectory, its first message "
          f"{missed_m:.2f} m along the path"
          + (" (the recorder subscribed after the AGV started)" if missed_m > 0.01 else "")
          + "\n"
          + report.format_summary(m) + f"\ntracking max at {t_max:.1f} s; largest stamp gaps "
          + ", ".join(f"{k} {1e3 * v:.0f} ms" for k, v in gaps.items())
          + f"; tracker stale_pose warnings: {stale}\nCPU [% of one core]: "
          + ", ".join(f"{k} {v:g}" for k, v in sorted(table.items(), key=lambda kv: -kv[1])))

    # what was recorded: every topic the Foxglove layout draws (docs/foxglove_layout.json
    # works from this bag), the SLAM pose in map, the whole trajectory, no reset of the filter
    from agv_msgs_py.mcap_io import bag_summary
    from tests.support.layout import layout_topics

    held = {t for t, n in bag_summary(plan.bag)["counts"].items() if n > 0}
    assert layout_topics() <= held, sorted(layout_topics() - held)
    assert odom_frames(plan.bag) == {("map", "base_link")}
    assert run.counts["/slam/odom"] > 20 * plan.duration_s  # 50 Hz joint states -> estimates
    assert np.linalg.norm(run.reference.poses[-1, :2] - np.asarray(plan.end_pose[:2])) < 2e-3
    tr, lm = m["tracking"], m["landmarks"]
    assert tr["samples"] > 20 * (plan.duration_s - 5.0)
    assert lm["passed_within_range"] >= MIN_RODS_PASSED[case]
    assert lm["duplicates"] == 0 and lm["passed_unmapped_rods"] == []
    assert lm["passed_mapped_exactly_once"] is True
    missed = mt.check_targets(m)
    assert missed == [], f"{case}: targets missed: {missed}"
    # at a rate the machine keeps up with, no node warns of anything but load (the soak's
    # rule: bench/soak.py), and no safety stop
    warnings = {log.stem: soak.warning_counts(log.read_text(errors="replace"))
                for log in sorted((tmp_path / "logs").glob("*.log"))}
    unexpected = soak.classify_warnings(warnings, "track")[2]
    assert unexpected == {}, warnings
