"""``slam_offline`` throughput in × real time, on the sample bag and on a long synthetic bag.

Design notes: ``docs/design.md`` (bench_offline.py).
"""

from __future__ import annotations

import math
import re
import subprocess
import time
from dataclasses import replace
from pathlib import Path

from bench.bench_common import OUT_DIR, REPO_ROOT, Row, SectionResult

TARGET_X = 300.0  # x real time per CPU-second, sample bag
TARGET_LARGE_X = 100.0  # x real time per CPU-second, the 1-hour 1000-landmark bag
PARAMS_FILE = REPO_ROOT / "bringup" / "stack.yaml"
GENERATOR_VERSION = 1
LARGE_DURATION_S = 3600.0
LARGE_RODS = 1000
#: The large world's loop: rods along both sides of it (595 m a lap, ~3 laps an hour).
LARGE_TRAJECTORY = {"length_m": 250.0, "width_m": 52.0, "corner_radius_m": 5.0}
LARGE_ROD_OFFSET_M = 2.5
#: Bag seconds of the 1-hour bag ``make bench`` replays (None: all; ~1 CPU-s per bag
#: second once the map is full: docs/results/bench.md).
LARGE_REPLAY_S: float | None = 600.0


def synthetic_bag_path(duration_s: float, seed: int, laser_rate_hz: float = 25.0,
                       rods: int = 0) -> Path:
    world = f"_rods{rods}" if rods else ""
    return OUT_DIR / (f"synthetic_{duration_s:.0f}s_seed{seed}_{laser_rate_hz:g}hz{world}"
                      f"_v{GENERATOR_VERSION}.mcap")


def large_world(n_rods: int = LARGE_RODS, seed: int = 0) -> object:
    """``n_rods`` 5 cm rods along both sides of the :data:`LARGE_TRAJECTORY` loop.

    Half on each side, ``LARGE_ROD_OFFSET_M`` from the path, evenly spaced by arc length
    with a seeded jitter (±0.15 m along, ±0.2 m across) so the map is no lattice.
    """
    import numpy as np

    from agv_control.trajectories import rounded_rectangle_path
    from agv_hw_sim.world import World

    path = rounded_rectangle_path(LARGE_TRAJECTORY["length_m"], LARGE_TRAJECTORY["width_m"],
                                  LARGE_TRAJECTORY["corner_radius_m"])
    rng = np.random.default_rng(seed)
    per_side = n_rods // 2
    rods = []
    for side, count in ((1.0, per_side), (-1.0, n_rods - per_side)):
        s = (np.arange(count) + 0.5) * path.length_m / count
        s = s + rng.uniform(-0.15, 0.15, size=count)
        x, y, th, _ = path.evaluate(np.mod(s, path.length_m))
        d = side * LARGE_ROD_OFFSET_M + rng.uniform(-0.2, 0.2, size=count)
        rods.append(np.column_stack([x - np.sin(th) * d, y + np.cos(th) * d,
                                     np.full(count, 0.05)]))
    return World(rods=np.vstack(rods), name=f"loop_{n_rods}_rods")


def write_synthetic_bag(path: Path, duration_s: float, seed: int = 0,
                        laser_rate_hz: float = 25.0, rods: int = 0) -> dict[str, float]:
    """Simulate ``duration_s`` of repeated laps into an MCAP bag at ``path``: the demo loop in
    the default hall, or with ``rods`` > 0 the :func:`large_world` loop."""
    from rosgraph_msgs.msg import Clock

    from agv_control.backstepping import Gains, control_law, tracking_error
    from agv_control.trajectories import make_trajectory
    from agv_hw_sim.lidar import LidarConfig
    from agv_hw_sim.sim_core import AgvSimulator, SimConfig
    from agv_hw_sim.world import default_world
    from agv_msgs_py import conventions as cv
    from agv_msgs_py.conversions import (
        make_joint_state,
        make_odometry,
        make_scan,
        ns_to_stamp,
    )
    from agv_msgs_py.mcap_io import McapWriter

    t0 = time.perf_counter()
    shape = LARGE_TRAJECTORY if rods else {}
    lap = make_trajectory("rounded_rectangle", **shape)
    laps = max(1, math.ceil(duration_s / lap.duration_s) + 1)
    traj = make_trajectory("rounded_rectangle", laps=laps, **shape)
    start = traj.start_pose()
    cfg = SimConfig(initial_x_m=float(start[0]), initial_y_m=float(start[1]),
                    initial_yaw_rad=float(start[2]), seed=seed,
                    laser=LidarConfig(rate_hz=laser_rate_hz))
    sim = AgvSimulator(cfg, large_world(rods, seed) if rods else default_world())
    gains = Gains()
    dt_ns = round(1e9 / cfg.physics_rate_hz)
    js_ns = round(1e9 / cfg.joint_states_rate_hz)
    scan_ns = round(1e9 / laser_rate_hz)
    lc = cfg.laser
    names = [cfg.robot.left_wheel_joint, cfg.robot.right_wheel_joint]
    end_ns = round(duration_s * 1e9)
    next_js, next_scan = 0, scan_ns
    v_cmd = w_cmd = 0.0
    counts = {"scan": 0, "joint_states": 0}
    tmp = path.with_suffix(".tmp")
    tmp.parent.mkdir(parents=True, exist_ok=True)
    with McapWriter(tmp) as out:
        while sim.time_ns <= end_ns:
            t = sim.time_ns
            if t >= next_js:
                next_js += js_ns
                ref = traj.sample(t * 1e-9)
                v_cmd, w_cmd = control_law(tracking_error(sim.pose, ref), ref.v, ref.w, gains)
                v, w = sim.twist
                out.write_message(cv.TOPIC_CLOCK, Clock(clock=ns_to_stamp(t)), t)
                out.write_message(cv.TOPIC_JOINT_STATES,
                                  make_joint_state(t, names, sim.encoder_angles(),
                                                   sim.wheel_rates), t)
                out.write_message(cv.TOPIC_GROUND_TRUTH,
                                  make_odometry(t, cv.FRAME_MAP, cv.FRAME_BASE_LINK, sim.pose,
                                                linear_velocity=v, angular_velocity=w), t)
                counts["joint_states"] += 1
            if t >= next_scan:
                next_scan += scan_ns
                out.write_message(cv.TOPIC_SCAN,
                                  make_scan(t, cfg.robot.laser_frame, sim.scan(), lc.angle_min_rad,
                                            lc.resolution_rad, lc.min_range_m, lc.max_range_m,
                                            scan_time=1.0 / laser_rate_hz), t)
                counts["scan"] += 1
            sim.step(dt_ns * 1e-9, v_cmd, w_cmd)
    tmp.replace(path)
    return {"generate_wall_s": time.perf_counter() - t0, **counts}


def _ref_fields() -> None:
    """Fail early with a clear message if the trajectory API changed (v, w names)."""
    from agv_control.trajectories import make_trajectory

    ref = make_trajectory("rounded_rectangle").sample(1.0)
    for name in ("v", "w"):
        if not hasattr(ref, name):
            raise AttributeError(f"ReferenceState has no '{name}' (fields: {vars(ref)})")


def ensure_synthetic_bag(duration_s: float, seed: int = 0, laser_rate_hz: float = 25.0,
                         rods: int = 0) -> tuple[Path, dict[str, float]]:
    """The cached synthetic bag (generated on the first call)."""
    path = synthetic_bag_path(duration_s, seed, laser_rate_hz, rods)
    if path.exists():
        return path, {"cached": 1.0}
    _ref_fields()
    return path, write_synthetic_bag(path, duration_s, seed, laser_rate_hz, rods)


def sample_bag() -> Path | None:
    bags = sorted((REPO_ROOT / "bags").glob("*.mcap"))
    return bags[0] if bags else None


def run_executable(bag: Path, out: Path, duration_s: float | None = None) -> dict[str, float]:
    """``slam_offline bag out --params-file stack.yaml`` as a user runs it."""
    from agv_msgs_py.ros_run import resolve_executable

    exe = resolve_executable("agv_slam", "slam_offline")
    extra = [] if duration_s is None else ["--duration", f"{duration_s:g}"]
    t0 = time.perf_counter()
    proc = subprocess.run([exe, str(bag), str(out), "--params-file", str(PARAMS_FILE), *extra],
                          check=False, capture_output=True, text=True, timeout=4 * 3600)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"slam_offline failed ({proc.returncode}): {proc.stderr.strip()}")
    m = re.search(r"([\d.]+) s of bag in ([\d.]+) s = (\d+)x real time", proc.stdout)
    reported = float(m.group(3)) if m else float("nan")
    return {"process_wall_s": wall, "reported_x": reported, "stdout": proc.stdout.strip()}  # type: ignore[dict-item]


def run_in_process(bag: Path, out: Path, profile: bool = False,
                   duration_s: float | None = None, compressed: bool = False
                   ) -> dict[str, object]:
    from agv_slam.offline import load_configs, replay

    slam_cfg, det_cfg = load_configs(str(PARAMS_FILE))
    if compressed:  # the opt-in compressed EKF (agv_slam/cekf.py)
        slam_cfg = replace(slam_cfg, estimator="compressed_ekf")
    prof_text = ""
    if profile:
        import cProfile
        import io
        import pstats

        pr = cProfile.Profile()
        pr.enable()
    cpu0 = time.process_time()
    res = replay(str(bag), str(out), slam_cfg, det_cfg, duration_s=duration_s)
    cpu_s = time.process_time() - cpu0
    if profile:
        pr.disable()
        s = io.StringIO()
        pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(15)
        prof_text = s.getvalue()
    st = res.stats
    return {"bag_duration_s": res.bag_duration_s, "wall_s": res.wall_s,
            "x_real_time": res.speed_x_real_time, "cpu_s": cpu_s,
            "x_real_time_per_cpu_s": res.bag_duration_s / cpu_s if cpu_s > 0 else float("inf"),
            "messages_in": res.messages_in,
            "messages_out": res.messages_out, "landmarks": res.n_landmarks,
            "wheel_states": st.wheel_states, "detections": st.detections,
            "late_detections": st.late_detections, "profile": prof_text}


def stage_costs(bag: Path) -> dict[str, float]:
    """Wall time [s] of each stage of a replay, run alone over the whole bag.

    Mirrors ``agv_slam.offline.replay`` step by step (same functions): reading +
    deserializing, the bag summary pass, the detector (scan -> PoseArray), the
    pipeline (EKF + timing policy) on pre-extracted inputs, building the output
    messages, and serializing + writing them.
    """
    from agv_msgs_py.conventions import TOPIC_JOINT_STATES, TOPIC_SCAN, TOPIC_SLAM_ODOM
    from agv_msgs_py.conversions import (
        landmark_array_to_points,
        stamp_to_ns,
        wheel_state,
    )
    from agv_msgs_py.mcap_io import McapWriter, bag_summary, deserialize, read_messages
    from agv_slam.detector_node import landmarks_from_scan
    from agv_slam.ekf_node import landmarks_message, odometry_from_estimate
    from agv_slam.offline import load_configs
    from agv_slam.pipeline_io import detections_in_laser_frame
    from agv_slam.slam_pipeline import SlamPipeline

    slam_cfg, det_cfg = load_configs(str(PARAMS_FILE))
    clock = time.perf_counter
    out: dict[str, float] = {}
    t = clock()
    bag_summary(bag)
    out["bag_summary"] = clock() - t
    t = clock()
    msgs = [(bm, deserialize(bm)) for bm in read_messages(bag, [TOPIC_JOINT_STATES, TOPIC_SCAN])]
    out["read_deserialize"] = clock() - t
    t = clock()
    events: list[tuple[str, object, int]] = []
    for bm, m in msgs:
        if bm.topic == TOPIC_SCAN:
            lm = landmarks_from_scan(m, det_cfg)
            events.append(("lm", (stamp_to_ns(lm.header.stamp), detections_in_laser_frame(
                landmark_array_to_points(lm), lm.header.frame_id, slam_cfg)), bm.log_time_ns))
            events.append(("msg", ("/landmarks", lm), bm.log_time_ns))
        else:
            ws = wheel_state(m, slam_cfg.robot.left_wheel_joint, slam_cfg.robot.right_wheel_joint)
            events.append(("ws", ws, bm.log_time_ns))
    out["detector_to_posearray"] = clock() - t
    pipe = SlamPipeline(slam_cfg)
    estimates = []
    maps = 0
    version = pipe.map_version
    t = clock()
    for kind, ev, _ in events:
        if kind == "ws":
            est = pipe.on_wheel_state(ev.stamp_ns, ev.left_position, ev.right_position,  # type: ignore[attr-defined]
                                      ev.left_velocity, ev.right_velocity)  # type: ignore[attr-defined]
            if est is not None:
                estimates.append(est)
        elif kind == "lm":
            pipe.on_landmarks(*ev)  # type: ignore[misc]
        pipe.drain_warnings()
        if pipe.map_version != version:
            version = pipe.map_version
            maps += 1
    out["pipeline_ekf"] = clock() - t
    t = clock()
    built = [odometry_from_estimate(e) for e in estimates]
    out["build_odometry_msgs"] = clock() - t
    t = clock()
    lm_msgs = [landmarks_message(pipe) for _ in range(maps)]
    out["build_slam_landmarks_msgs"] = clock() - t
    t = clock()
    with McapWriter(OUT_DIR / "offline" / "stage_write.mcap") as w:
        for i, m in enumerate(built):
            w.write_message(TOPIC_SLAM_ODOM, m, i)
        for i, m in enumerate(lm_msgs):
            w.write_message("/slam/landmarks", m, i)
        for _, ev, log_ns in events:
            if _ == "msg":
                w.write_message(ev[0], ev[1], log_ns)  # type: ignore[index]
    out["serialize_write"] = clock() - t
    out["messages_written"] = float(len(built) + len(lm_msgs) + sum(e[0] == "msg" for e in events))
    out["slam_landmarks_written"] = float(maps)
    return out


def bench_bag(label: str, bag: Path, profile: bool,
              duration_s: float | None = None) -> dict[str, object]:
    """Replay ``bag`` in this process and through the executable; the two outputs must
    be byte-identical (determinism: same input, same bytes)."""
    out_dir = OUT_DIR / "offline"
    # the same file name in two directories: the bag's metadata record holds its own name
    a, b = out_dir / "inproc" / f"{label}.mcap", out_dir / "exe" / f"{label}.mcap"
    for d in (a, b):
        d.parent.mkdir(parents=True, exist_ok=True)
    inproc = run_in_process(bag, a, profile=profile, duration_s=duration_s)
    exe = run_executable(bag, b, duration_s)
    dur = float(inproc["bag_duration_s"])  # type: ignore[arg-type]
    identical = a.read_bytes() == b.read_bytes()
    return {"bag": str(bag.relative_to(REPO_ROOT)), "size_bytes": bag.stat().st_size,
            **inproc, "exe_wall_s": exe["process_wall_s"],
            "exe_x_real_time": dur / float(exe["process_wall_s"]),  # type: ignore[arg-type]
            "exe_reported_x": exe["reported_x"], "exe_stdout": exe["stdout"],
            "outputs_byte_identical": identical}


def odom_difference(a: Path, b: Path) -> tuple[float, float]:
    """Largest position [m] and heading [rad] difference of two outputs' /slam/odom (the
    same stamps required; inf if not)."""
    from agv_msgs_py.conversions import odometry_to_planar
    from agv_msgs_py.mcap_io import deserialize, read_messages

    def odom(p: Path) -> tuple[list[int], list[tuple[float, float, float]]]:
        stamps, poses = [], []
        for bm in read_messages(p, topics=["/slam/odom"]):
            q = odometry_to_planar(deserialize(bm))
            stamps.append(q.stamp_ns)
            poses.append(tuple(float(v) for v in q.pose))
        return stamps, poses  # type: ignore[return-value]

    (sa, pa), (sb, pb) = odom(a), odom(b)
    if sa != sb:
        return math.inf, math.inf
    dpos = max((math.hypot(u[0] - v[0], u[1] - v[1]) for u, v in zip(pa, pb, strict=True)),
               default=0.0)
    dyaw = max((abs(math.remainder(u[2] - v[2], 2 * math.pi))
                for u, v in zip(pa, pb, strict=True)), default=0.0)
    return dpos, dyaw


def bench_compressed(label: str, bag: Path, duration_s: float | None) -> dict[str, object]:
    """Replay ``bag`` in this process with ``compressed_ekf`` on; the difference of its
    /slam/odom to the plain in-process replay of :func:`bench_bag` (run before)."""
    out = OUT_DIR / "offline" / "compressed" / f"{label}.mcap"
    out.parent.mkdir(parents=True, exist_ok=True)
    d = run_in_process(bag, out, duration_s=duration_s, compressed=True)
    dpos, dyaw = odom_difference(OUT_DIR / "offline" / "inproc" / f"{label}.mcap", out)
    return {**d, "odom_max_dpos_m": dpos, "odom_max_dyaw_rad": dyaw}


def run(quick: bool = False, large_duration_s: float | None = LARGE_REPLAY_S) -> SectionResult:
    """The sample bag, the 10-min demo-loop bag and the 1-hour 1000-rod bag (replayed for
    ``large_duration_s`` of bag time, None = all of it; quick: a 2-min bag of that world)."""
    t_start = time.perf_counter()
    res = SectionResult("offline")
    bags: list[tuple[str, Path, str, float | None, float | None]] = []
    sample = sample_bag()
    if sample is not None:
        bags.append(("sample", sample, f"sample bag {sample.name}", None, TARGET_X))
    else:
        p, gen = ensure_synthetic_bag(70.0, seed=1)
        res.details["sample_generated"] = gen
        bags.append(("sample", p, "no bag in bags/: one-lap bag from the sim cores", None,
                     TARGET_X))
    long_s = 60.0 if quick else 600.0
    p, gen = ensure_synthetic_bag(long_s, seed=0)
    res.details["synthetic_generated"] = gen
    bags.append(("synthetic", p, f"synthetic {long_s / 60:.0f} sim-min bag", None, None))
    large_bag_s = 120.0 if quick else LARGE_DURATION_S  # quick: a 2-min bag of that world
    p, gen = ensure_synthetic_bag(large_bag_s, seed=0, rods=LARGE_RODS)
    res.details["large_generated"] = gen
    large_s = None if quick else large_duration_s
    part = "" if large_s is None else f", first {large_s:.0f} s of it"
    span = "1-hour" if large_bag_s == 3600.0 else f"{large_bag_s / 60:.0f}-min"
    bags.append(("large", p, f"synthetic {span} {LARGE_RODS}-rod bag{part}",
                 large_s, TARGET_LARGE_X))
    for label, bag, what, duration_s, target in bags:
        d = bench_bag(label, bag, profile=False, duration_s=duration_s)
        res.details[label] = d
        if label == "sample":
            try:
                st = stage_costs(bag)
            except Exception as exc:  # noqa: BLE001 - the tool's internals may move
                st = {"error": repr(exc)}  # type: ignore[dict-item]
            res.details["stages_on_sample"] = st
            if "error" not in st:
                dur = float(d["bag_duration_s"])  # type: ignore[arg-type]
                parts = [k for k in st if k not in ("messages_written", "slam_landmarks_written")]
                res.rows.append(Row(
                    "offline", "replay cost per second of bag, by stage (sample bag, wall)",
                    f"{sum(st[k] for k in parts) / dur * 1e3:.1f} ms/s",
                    f"<= {1e3 / TARGET_X:.1f} ms/s",
                    sum(st[k] for k in parts) / dur <= 1.0 / TARGET_X,
                    ", ".join(f"{k} {st[k] / dur * 1e3:.1f}" for k in parts)))
        per_cpu = float(d["x_real_time_per_cpu_s"])  # type: ignore[arg-type]
        res.rows.append(Row(
            "offline", f"slam_offline on {what} ({float(d['bag_duration_s']):.0f} s), "  # type: ignore[arg-type]
            "x real time per CPU-s / wall (loop) / wall (process)",
            f"{per_cpu:.0f}x / {float(d['x_real_time']):.0f}x / "  # type: ignore[arg-type]
            f"{float(d['exe_x_real_time']):.0f}x",  # type: ignore[arg-type]
            "" if target is None else f">= {target:.0f}x per CPU-s",
            None if target is None else per_cpu >= target,
            f"{d['wheel_states']} joint states + {d['detections']} scans, "
            f"{d['landmarks']} landmarks at the end; two runs (in-process, executable) "
            f"byte-identical: {d['outputs_byte_identical']}; process = incl. start-up"))
        if label == "synthetic":
            continue
        cd = bench_compressed(label, bag, duration_s)
        res.details[f"{label}_compressed"] = cd
        c_cpu = float(cd["x_real_time_per_cpu_s"])  # type: ignore[arg-type]
        res.rows.append(Row(
            "offline", f"slam_offline with compressed_ekf on {what}: x real time per CPU-s "
            "(plain EKF, same run)", f"{c_cpu:.0f}x ({per_cpu:.0f}x)",
            "" if target is None else f">= {target:.0f}x per CPU-s",
            None if target is None else c_cpu >= target,
            f"{cd['landmarks']} landmarks at the end; /slam/odom vs the plain replay: max "
            f"{float(cd['odom_max_dpos_m']):.1e} m, {float(cd['odom_max_dyaw_rad']):.1e} rad "  # type: ignore[arg-type]
            "(in-process runs; area 12 m, switch 3 m, reach 9 m)"))
    missed = any(r.ok is False for r in res.rows)
    if missed and not quick:  # where the target is missed: a profile of the tool's loop
        prof = run_in_process(bags[0][1], OUT_DIR / "offline" / "profiled.mcap", profile=True)
        res.details["profile_sample_tottime"] = prof["profile"]
    res.wall_s = time.perf_counter() - t_start
    return res


if __name__ == "__main__":
    import sys

    from bench.bench_common import format_table

    large = None if "--large-full" in sys.argv else LARGE_REPLAY_S
    r = run(quick="--quick" in sys.argv, large_duration_s=large)
    print(format_table(r.rows))
    print(r.details.get("stages_on_sample"))
    print(r.details.get("profile_sample_tottime", ""))

