"""Soak: the whole stack (with the recorder) for 10 minutes of wall time, repeated laps.

    python bench/soak.py [--duration 600] [--rate 2.5] [--expect track|safe] [--window 60]
        [--out out/soak] [--params-file F] [--no-record] [--keep-bag] [--keep-timeouts]
        [--domain-id N]

Every ``--window`` wall seconds it samples, from outside: RSS and CPU per node, the detector
and EKF hop latencies, the sim time advanced (achieved real-time factor), SLAM error and the
tracker's |e|, the *true* |e| (/ground_truth vs /reference_pose) while the AGV moves, the map
against the rods, and /tracker/status and /slam/status. At the end it counts warnings per
cause from the logs and judges the run: ``--expect track`` (the machine keeps up: |e| <= 10
cm, SLAM <= 3 cm, map = every rod passed, no safety stop, no unexpected warning) or ``--expect safe``
(over capacity: the AGV never moves more than 0.3 m from its reference, the map stays clean,
the stack reports ``[overload]``). Safety deadlines (``pose_timeout_s``, ``cmd_timeout_s``)
stay as in the stack at any rate; only the EKF's buffering horizon ``detection_latency_s``
scales with rate / 1.5 (``--keep-timeouts``: not even that). Exit 0 pass, 1 a check
failed, 2 the stack failed. See docs/safety.md.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import os
import re
import sys
import threading
import time
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
if not __package__:  # `python bench/soak.py`: the repo root makes `bringup` importable
    sys.path.insert(0, str(REPO_ROOT))

from agv_msgs_py.cdr import decode_header, doubles_after_header  # noqa: E402
from bringup import supervisor as sv  # noqa: E402

#: Two map landmarks closer than this are one rod mapped twice [m] (rods are >= 2.8 m apart).
DUPLICATE_M = 1.0
#: A map landmark farther than this from every rod is spurious [m].
SPURIOUS_M = 0.5
#: RSS growth allowed per node between the end of the first window and the end [MB].
RSS_GROWTH_LIMIT_MB = 16.0
#: Latency median (window p50) allowed in the last third of the windows, relative to the
#: first third's (medians of the windows' p50, plus 2 ms).
LATENCY_DRIFT = 2.0
#: Windows per third below which the drift is reported, not judged.
DRIFT_MIN_PER_THIRD = 2
#: Warning causes a loaded, shared machine produces by itself (counted, not failed).
LOAD_WARNINGS = {"behind_real_time", "stale_pose", "late_detection", "late_joint_state",
                 "saturation", "overload"}
#: Safety stops: the stack protecting itself. Unexpected when it should track (``--expect
#: track``), counted when it is over capacity (``--expect safe``).
SAFETY_WARNINGS = {"following_error", "pose_jump", "estimator_status", "off_path",
                   "inconsistent", "lost"}
#: What a starved machine also shows over capacity: a node that did not get /clock for 3 s,
#: detections buffered while their joint states wait in a queue (expected with ``safe``).
OVERLOAD_SYMPTOMS = {"clock_stalled", "pending_overflow", "late_joint_state"}
#: Over capacity the AGV must never move this far from its reference [m] (true pose).
SAFE_MOVING_ERROR_M = 0.3
#: When the machine keeps up: tracking |e| and SLAM error bounds [m].
TRACK_ERROR_M = 0.10
TRACK_SLAM_ERROR_M = 0.03
#: Ground truth kept to compare references that arrive late [ns of stamps].
GT_HISTORY_NS = 10_000_000_000
#: A rod counts as passed when it was in view (within PASS_RANGE_M, in the FOV, not occluded)
#: at a true pose at least PASS_MARGIN_S of sim time before the run ended: the map must hold
#: it then (a tentative needs 3 sightings, 0.15 s of 20 Hz scans). The closed-loop test's rule.
PASS_RANGE_M = 8.0
PASS_MARGIN_S = 2.0
#: Sim time between the true poses kept for that [s].
PATH_SAMPLE_S = 0.1
#: The true pose moves faster than this: the AGV is moving [m/s].
MOVING_SPEED_M_S = 0.02
#: The highest real-time factor the 2-core machine sustains with the whole stack and the
#: recorder (3x missed |e| <= 10 cm in 1 window of 3 of a make soak; docs/reliability.md).
SUSTAINED_RATE = 2.5
#: The demo's real-time factor: the stack's sim-time timeouts are tuned for it.
DEMO_RATE = 1.5
NODES = ("record", "agv_sim", "robot_state", "landmark_detector", "ekf_slam", "backstepping_tracker")
_STAMP_RE = re.compile(r"^\[(?:WARN|ERROR|INFO|DEBUG)\] \[(\d+\.\d+)\]")
_WARN_RE = re.compile(r"\[WARN\].*?\]: \[(\w+)\](.*?)(?:\(x(\d+) so far\))?\s*$")


# --- readers of the few fields the soak samples (agv_msgs_py.cdr does the decoding) ------
def cdr_stamp_ns(data: bytes) -> int:
    """Header stamp of a message whose first field is std_msgs/Header [ns]."""
    h = decode_header(data)
    return h.sec * 1_000_000_000 + h.nanosec


def odometry_xy(data: bytes) -> tuple[float, float]:
    """pose.pose.position (x, y) of a serialized nav_msgs/Odometry."""
    x, y = doubles_after_header(data, 2, strings=1)
    return x, y


def odometry_pose(data: bytes) -> tuple[float, float, float]:
    """pose.pose (x, y, yaw) of a serialized planar nav_msgs/Odometry."""
    x, y, _, _, _, qz, qw = doubles_after_header(data, 7, strings=1)
    return x, y, 2.0 * math.atan2(qz, qw)


def odometry_speed(data: bytes) -> float:
    """|twist.twist.linear.x| of a serialized nav_msgs/Odometry (after pose + covariance)."""
    (v,) = doubles_after_header(data, 1, strings=1, skip=7 + 36)
    return abs(v)


def position_error(data: bytes) -> float:
    """|(e1, e2)| [m] of a serialized /tracking_error (Vector3Stamped: e1, e2, e3 of Eq. 3)."""
    e1, e2 = doubles_after_header(data, 2)
    return math.hypot(e1, e2)


# --- process sampling ----------------------------------------------------------------------
def proc_rss_mb(pid: int) -> float:
    """VmRSS of a process [MB]."""
    with open(f"/proc/{pid}/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return math.nan


def proc_cpu_s(pid: int) -> float:
    """utime + stime of a process [s]."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
        rest = fh.read().rsplit(")", 1)[1].split()
    return (int(rest[11]) + int(rest[12])) / os.sysconf("SC_CLK_TCK")


def percentiles_ms(values_s: list[float]) -> dict[str, float]:
    if not values_s:
        return {"n": 0, "p50": math.nan, "p95": math.nan, "max": math.nan}
    a = np.asarray(values_s) * 1e3
    return {"n": int(a.size), "p50": round(float(np.percentile(a, 50)), 3),
            "p95": round(float(np.percentile(a, 95)), 3), "max": round(float(a.max()), 3)}


def map_check(points: np.ndarray, rods: np.ndarray) -> dict[str, Any]:
    """Duplicates and spurious landmarks of a map against the true rods."""
    n = len(points)
    if n == 0:
        return {"n": 0, "duplicates": 0, "spurious": 0, "min_separation_m": math.inf,
                "max_error_m": math.nan}
    d = np.hypot(*(points[:, None, :] - rods[None, :, :]).transpose(2, 0, 1))
    nearest = d.argmin(axis=1)
    err = d[np.arange(n), nearest]
    matched = nearest[err <= SPURIOUS_M]
    dup_rods = int(np.sum(np.bincount(matched, minlength=len(rods)) > 1))
    sep = math.inf
    if n > 1:
        pp = np.hypot(*(points[:, None, :] - points[None, :, :]).transpose(2, 0, 1))
        pp[np.arange(n), np.arange(n)] = np.inf
        sep = float(pp.min())
    close_pairs = 0 if n < 2 else int(np.sum(np.triu(pp < DUPLICATE_M, 1)))
    return {"n": n, "duplicates": max(dup_rods, close_pairs), "spurious": int(np.sum(err > SPURIOUS_M)),
            "min_separation_m": round(sep, 3),
            "max_error_m": round(float(err[err <= SPURIOUS_M].max()), 4) if matched.size else math.nan}


class Sampler:
    """Everything the soak measures from its raw subscriptions (thread-safe)."""

    def __init__(self, rods: np.ndarray) -> None:
        self.lock = threading.Lock()
        self.rods = rods
        self.scan_t: dict[int, float] = {}
        self.js_t: dict[int, float] = {}
        self.gt: dict[int, tuple[float, float]] = {}
        self.path: list[tuple[int, float, float, float]] = []  # true (stamp, x, y, yaw)
        self._gt_hist: deque[tuple[int, float, float, float]] = deque()  # stamp, x, y, speed
        self._refs: list[tuple[int, float, float]] = []  # (stamp, x, y) not yet compared
        self.true_err: list[float] = []  # |reference − true position| at reference stamps
        self.true_err_moving: list[float] = []  # ... while the AGV moves
        self.trajectory_time_s = 0.0  # the tracker's, from /tracker/status
        self.statuses: dict[str, dict[str, int]] = {"/tracker/status": {},
                                                    "/slam/status": {}}
        self.det_lat: list[float] = []
        self.ekf_lat: list[float] = []
        self.slam_err: list[float] = []
        self.track_err: list[float] = []
        self.counts = dict.fromkeys(("/scan", "/landmarks", "/joint_states", "/slam/odom",
                                     "/cmd_vel", "/slam/landmarks"), 0)
        self.sim_time_ns = 0
        self.worst_map: dict[str, Any] = map_check(np.zeros((0, 2)), rods)
        self.last_map: dict[str, Any] = self.worst_map
        self.duplicate_events = 0

    @staticmethod
    def _prune(d: dict[int, Any], newest: int, keep_ns: int = 5_000_000_000) -> None:
        if len(d) > 2000:
            for k in [k for k in d if k < newest - keep_ns]:
                del d[k]

    def on_scan(self, data: bytes) -> None:
        s, t = cdr_stamp_ns(data), time.monotonic()
        with self.lock:
            self.counts["/scan"] += 1
            self.scan_t[s] = t
            self._prune(self.scan_t, s)

    def on_landmarks(self, data: bytes) -> None:
        s, t = cdr_stamp_ns(data), time.monotonic()
        with self.lock:
            self.counts["/landmarks"] += 1
            t0 = self.scan_t.pop(s, None)
            if t0 is not None:
                self.det_lat.append(t - t0)

    def on_joint_states(self, data: bytes) -> None:
        s, t = cdr_stamp_ns(data), time.monotonic()
        with self.lock:
            self.counts["/joint_states"] += 1
            self.js_t[s] = t
            self.sim_time_ns = max(self.sim_time_ns, s)
            self._prune(self.js_t, s)

    def on_ground_truth(self, data: bytes) -> None:
        s = cdr_stamp_ns(data)
        x, y, yaw = odometry_pose(data)
        xy = (x, y)
        speed = odometry_speed(data)
        with self.lock:
            if not self.path or s - self.path[-1][0] >= PATH_SAMPLE_S * 1e9:
                self.path.append((s, x, y, yaw))
            self.gt[s] = xy
            self._prune(self.gt, s)
            self._compare_references((s, xy[0], xy[1], speed))

    def _compare_references(self, gt: tuple[int, float, float, float]) -> None:
        """|reference − true position| for every reference stamped up to this ground truth,
        the truth linearly interpolated at the reference's stamp between the two ground
        truths around it (the last ``GT_HISTORY_NS`` of them are kept)."""
        hist = self._gt_hist
        hist.append(gt)
        while hist and hist[0][0] < gt[0] - GT_HISTORY_NS:
            hist.popleft()
        stamps = [h[0] for h in hist]
        keep = []
        for s, x, y in self._refs:
            if s > gt[0]:
                keep.append((s, x, y))
                continue
            k = bisect.bisect_left(stamps, s)
            if k == 0 and stamps[0] != s:
                continue  # older than the kept truth
            a, b = hist[max(k - 1, 0)], hist[k]
            f = 0.0 if b[0] == a[0] else (s - a[0]) / (b[0] - a[0])
            gx, gy = a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2])
            e = math.hypot(x - gx, y - gy)
            self.true_err.append(e)
            if max(a[3], b[3]) > MOVING_SPEED_M_S:
                self.true_err_moving.append(e)
        self._refs = keep

    def on_reference(self, data: bytes) -> None:
        s = cdr_stamp_ns(data)
        x, y = doubles_after_header(data, 2)
        with self.lock:
            self._refs.append((s, x, y))

    def on_status(self, topic: str, msg: Any) -> None:
        from agv_msgs_py.conversions import diagnostic_level

        values = {kv.key: kv.value for kv in msg.values}
        what = values.get("status", "") or values.get("cause", "") or "ok"
        if values.get("status") and values.get("cause"):
            what += f": {values['cause']}"
        elif values.get("status") == "tracking" and diagnostic_level(msg) == 1:
            what = "tracking, slowed (overload)"
        key = f"{diagnostic_level(msg)}: {what}"
        with self.lock:
            self.statuses[topic][key] = self.statuses[topic].get(key, 0) + 1
            for kv in msg.values:
                if kv.key == "trajectory_time_s":
                    self.trajectory_time_s = float(kv.value)

    def on_slam_odom(self, data: bytes) -> None:
        s, t = cdr_stamp_ns(data), time.monotonic()
        x, y = odometry_xy(data)
        with self.lock:
            self.counts["/slam/odom"] += 1
            t0 = self.js_t.pop(s, None)
            if t0 is not None:
                self.ekf_lat.append(t - t0)
            g = self.gt.get(s)
            if g is not None:
                self.slam_err.append(math.hypot(x - g[0], y - g[1]))

    def on_cmd(self, data: bytes) -> None:
        with self.lock:
            self.counts["/cmd_vel"] += 1

    def on_tracking_error(self, data: bytes) -> None:
        e = position_error(data)
        with self.lock:
            self.track_err.append(e)

    def on_map(self, msg: Any) -> None:
        from agv_msgs_py.conversions import landmark_array_to_points

        check = map_check(landmark_array_to_points(msg), self.rods)
        with self.lock:
            self.counts["/slam/landmarks"] += 1
            self.last_map = check
            if check["duplicates"]:
                self.duplicate_events += 1
            if check["duplicates"] >= self.worst_map["duplicates"]:
                self.worst_map = check

    def take_window(self) -> dict[str, Any]:
        """Statistics since the last call (counts are differences)."""
        with self.lock:
            true_all, true_moving, self.true_err, self.true_err_moving = (
                self.true_err, self.true_err_moving, [], [])
            det, ekf, self.det_lat, self.ekf_lat = self.det_lat, self.ekf_lat, [], []
            se, te, self.slam_err, self.track_err = self.slam_err, self.track_err, [], []
            counts = dict(self.counts)
            sim_ns = self.sim_time_ns
            last_map = dict(self.last_map)
        return {"detector_latency_ms": percentiles_ms(det), "ekf_latency_ms": percentiles_ms(ekf),
                "slam_error_m": {"rms": round(float(np.sqrt(np.mean(np.square(se)))), 4) if se
                                 else math.nan, "max": round(max(se), 4) if se else math.nan},
                "tracking_error_max_m": round(max(te), 4) if te else math.nan,
                "true_error_max_m": round(max(true_all), 4) if true_all else math.nan,
                "true_error_moving_max_m": round(max(true_moving), 4) if true_moving else 0.0,
                "counts": counts, "sim_time_s": sim_ns * 1e-9, "map": last_map}


def subscribe_raw(probe: Any, sampler: Sampler) -> None:
    """Raw (CDR, no deserialization) subscriptions on the soak's probe node."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import PoseArray, PoseStamped, TwistStamped, Vector3Stamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState, LaserScan

    from agv_msgs_py import conventions as cv
    from agv_msgs_py import qos

    node = probe.node
    for topic, typ, cb, qos_ in (
            (cv.TOPIC_SCAN, LaserScan, sampler.on_scan, qos.SENSOR_QOS),
            (cv.TOPIC_LANDMARKS, PoseArray, sampler.on_landmarks, qos.RELIABLE_QOS),
            (cv.TOPIC_JOINT_STATES, JointState, sampler.on_joint_states, qos.RELIABLE_QOS),
            (cv.TOPIC_GROUND_TRUTH, Odometry, sampler.on_ground_truth, qos.RELIABLE_QOS),
            (cv.TOPIC_SLAM_ODOM, Odometry, sampler.on_slam_odom, qos.RELIABLE_QOS),
            (cv.TOPIC_CMD_VEL, TwistStamped, sampler.on_cmd, qos.RELIABLE_QOS),
            (cv.TOPIC_TRACKING_ERROR, Vector3Stamped, sampler.on_tracking_error,
             qos.RELIABLE_QOS),
            (cv.TOPIC_REFERENCE_POSE, PoseStamped, sampler.on_reference, qos.RELIABLE_QOS)):
        node.create_subscription(typ, topic, cb, qos_, raw=True)
    node.create_subscription(PoseArray, cv.TOPIC_SLAM_LANDMARKS, sampler.on_map, qos.RELIABLE_QOS)
    for topic in (cv.TOPIC_TRACKER_STATUS, cv.TOPIC_SLAM_STATUS):
        node.create_subscription(DiagnosticStatus, topic,
                                 lambda m, t=topic: sampler.on_status(t, m),
                                 qos.qos_for_topic(topic))


def warning_counts(log_text: str, since_epoch_s: float = 0.0) -> dict[str, int]:
    """Warnings per cause in a node log (ThrottledWarner lines carry a running count),
    counting only those logged at or after ``since_epoch_s`` (the log's wall-clock stamps):
    warnings of the start-up, before the stack was up, are not the soak's findings."""
    out: dict[str, int] = {}
    before: dict[str, int] = {}
    for line in log_text.splitlines():
        t = _STAMP_RE.search(line)
        early = t is not None and float(t.group(1)) < since_epoch_s
        m = _WARN_RE.search(line)
        if m:
            n = int(m.group(3)) if m.group(3) else 1
            if early:
                before[m.group(1)] = max(before.get(m.group(1), 0), n)
            else:
                out[m.group(1)] = max(out.get(m.group(1), 0), n - before.get(m.group(1), 0))
        elif ("[WARN]" in line or "[ERROR]" in line) and not early:
            out["(other)"] = out.get("(other)", 0) + 1
    return out


def classify_warnings(warnings: dict[str, dict[str, int]], expect: str = "track"
                      ) -> tuple[dict[str, dict[str, int]], dict[str, dict[str, int]],
                                 dict[str, dict[str, int]]]:
    """Split per-node warning counts into (load, safety, unexpected).

    ``expect`` "track": only LOAD_WARNINGS are expected; "safe" (over capacity): the safety
    stops and OVERLOAD_SYMPTOMS too. The recorder's ``clock_stalled`` is always load: it
    starts before agv_sim and stops after it, so it waits for /clock for as long as agv_sim
    takes to start or stop. A safety warning is counted in ``safety`` as well.
    """
    expected = LOAD_WARNINGS | (SAFETY_WARNINGS | OVERLOAD_SYMPTOMS if expect == "safe"
                                else set())
    load: dict[str, dict[str, int]] = {}
    safety: dict[str, dict[str, int]] = {}
    unexpected: dict[str, dict[str, int]] = {}
    for node, causes in warnings.items():
        for cause, n in causes.items():
            if not n:
                continue
            if node == "record" and cause == "clock_stalled":
                load.setdefault(node, {})[cause] = n
                continue
            if cause in SAFETY_WARNINGS:
                safety.setdefault(node, {})[cause] = n
            (load if cause in expected else unexpected).setdefault(node, {})[cause] = n
    return load, safety, unexpected

def chunk_stats(bag: Path) -> dict[str, Any]:
    """Uncompressed bytes per second of log time and chunk spacing of a finished bag."""
    from mcap.reader import make_reader

    with open(bag, "rb") as fh:
        summary = make_reader(fh).get_summary()
    if summary is None or not summary.chunk_indexes:
        return {}
    cis = summary.chunk_indexes
    t0 = min(c.message_start_time for c in cis)
    t1 = max(c.message_end_time for c in cis)
    raw = sum(c.uncompressed_size for c in cis)
    dur = max((t1 - t0) * 1e-9, 1e-9)
    starts = sorted(c.message_start_time for c in cis)
    gaps = np.diff(starts) * 1e-9 if len(starts) > 1 else np.zeros(1)
    return {"chunks": len(cis), "uncompressed_bytes": int(raw), "bag_bytes": bag.stat().st_size,
            "log_duration_s": round(dur, 1), "uncompressed_bytes_per_s": round(raw / dur),
            "chunk_fill_time_1mib_s": round((1 << 20) / (raw / dur), 2),
            "chunk_spacing_s": {"median": round(float(np.median(gaps)), 2),
                                "max": round(float(gaps.max()), 2)}}


def rss_growth(samples: list[dict[str, Any]], node: str) -> dict[str, float]:
    """RSS at the first window's end, at the end, growth, and the fitted slope [MB/h]."""
    pts = [(s["wall_s"], s["nodes"][node]["rss_mb"]) for s in samples
           if node in s["nodes"] and math.isfinite(s["nodes"][node]["rss_mb"])]
    if len(pts) < 2:
        return {"first_mb": math.nan, "last_mb": math.nan, "growth_mb": math.nan,
                "slope_mb_per_h": math.nan}
    t, r = np.array(pts).T
    slope = float(np.polyfit(t, r, 1)[0]) * 3600.0 if len(pts) > 2 else math.nan
    return {"first_mb": round(float(r[0]), 1), "last_mb": round(float(r[-1]), 1),
            "max_mb": round(float(r.max()), 1), "growth_mb": round(float(r[-1] - r[0]), 1),
            "slope_mb_per_h": round(slope, 1)}


def build_specs(args: argparse.Namespace, stack: dict[str, dict[str, Any]], bag: Path
                ) -> tuple[list[Any], float]:
    """Stack specs with the soak's overrides; returns (specs, trajectory duration [s])."""
    from agv_control.trajectories import trajectory_from_parameters

    tracker = dict(stack.get("backstepping_tracker", {}))
    one_lap = trajectory_from_parameters({**tracker, "laps": 1}).duration_s
    laps = min(1000, math.ceil(args.duration * args.rate / one_lap) + 1)
    traj = trajectory_from_parameters({**tracker, "laps": laps})
    start = [float(v) for v in traj.start_pose()]
    initial = {"initial_x_m": start[0], "initial_y_m": start[1], "initial_yaw_rad": start[2]}
    overrides: dict[str, dict[str, Any]] = {
        "record": {"output": str(bag.resolve())},
        "agv_sim": {**initial, "real_time_factor": float(args.rate)},
        "ekf_slam": dict(initial),
        "backstepping_tracker": {"laps": laps},
    }
    if not args.keep_timeouts:
        # The EKF's buffering horizon (how late a detection may arrive and still be applied
        # at its own stamp) scales with the rate: a larger one changes no safety deadline.
        # The safety deadlines (pose_timeout_s, cmd_timeout_s) are physics: the AGV moves
        # in sim time, so they stay as in the stack whatever the rate.
        k = max(1.0, args.rate / DEMO_RATE)
        slam = stack.get("ekf_slam", {})
        overrides["ekf_slam"]["timing.detection_latency_s"] = round(
            k * float(slam.get("timing.detection_latency_s", 0.1)), 4)
    specs = [replace(s, params={**s.params, **overrides.get(s.name, {})})
             for s in sv.default_stack() if not (args.no_record and s.name == "record")]
    return specs, float(traj.duration_s)


def sample_nodes(sup: Any, cpu0: dict[str, float], t_prev: float, now: float
                 ) -> dict[str, dict[str, float]]:
    out = {}
    for name, p in sup.processes.items():
        try:
            cpu = proc_cpu_s(p.proc.pid)
            rss = proc_rss_mb(p.proc.pid)
        except OSError:
            out[name] = {"rss_mb": math.nan, "cpu_pct": math.nan}
            continue
        out[name] = {"rss_mb": round(rss, 1),
                     "cpu_pct": round(100.0 * (cpu - cpu0.get(name, cpu)) / max(now - t_prev, 1e-9),
                                      1)}
        cpu0[name] = cpu
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    from agv_hw_sim.world import default_world, load_world

    params_file = Path(args.params_file).resolve()
    stack = sv.load_stack(params_file)
    world_file = stack.get("agv_sim", {}).get("world_file") or ""
    world = load_world(world_file) if world_file else default_world()
    rods = world.rod_positions
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bag = out / "soak.mcap"
    if bag.exists():
        bag.unlink()
    specs, traj_s = build_specs(args, stack, bag)
    overrides = {s.name: {k: v for k, v in s.params.items()
                          if k in ("timing.detection_latency_s", "pose_timeout_s", "laps", "cmd_timeout_s",
                                   "real_time_factor")} for s in specs}
    sampler = Sampler(np.asarray(rods, dtype=float))
    report: dict[str, Any] = {"duration_wall_s": args.duration, "rate": args.rate,
                              "expect": args.expect,
                              "rods": np.asarray(rods, dtype=float).tolist(),
                              "window_s": args.window, "trajectory_s": round(traj_s, 1),
                              "overrides": overrides,
                              "nodes": [s.name for s in specs], "windows": []}
    t_start = time.monotonic()
    with sv.reserved_domain(args.domain_id) as did, sv.Supervisor(
            specs, domain_id=did, log_dir=out / "logs", params_file=params_file,
            start_timeout_s=60.0) as sup:
        print(f"[soak] ROS_DOMAIN_ID={did}; {args.duration:.0f} s wall at {args.rate:g}x, "
              f"windows of {args.window:.0f} s; logs in {out / 'logs'}", flush=True)
        assert sup.probe is not None
        subscribe_raw(sup.probe, sampler)
        sup.start()
        sup.wait_for_data(("/slam/odom", "/cmd_vel", "/landmarks"), 60.0, "data flow")
        print(f"[soak] stack up after {time.monotonic() - t_start:.1f} s", flush=True)
        report["stack_up_epoch_s"] = time.time()
        sampler.take_window()  # drop the start-up transient
        cpu0: dict[str, float] = {}
        sample_nodes(sup, cpu0, 0.0, 1.0)
        t0 = t_prev = time.monotonic()
        sim_prev = sampler.take_window()["sim_time_s"]
        prev_counts = dict(sampler.counts)
        died: str | None = None
        while (now := time.monotonic()) < t0 + args.duration:
            try:
                end = min(t_prev + args.window, t0 + args.duration)
                sup.wait_until(lambda end=end: time.monotonic() >= end, args.window + 5.0,
                               "window")
            except sv.StackError as exc:
                died = str(exc)
                print(f"[soak] FAILED: {exc}", flush=True)
                break
            except KeyboardInterrupt:
                report["interrupted"] = True
                print("[soak] interrupted: stopping the stack, reporting what was measured",
                      flush=True)
                break
            now = time.monotonic()
            w = sampler.take_window()
            w["wall_s"] = round(now - t0, 1)
            w["nodes"] = sample_nodes(sup, cpu0, t_prev, now)
            counts = w.pop("counts")
            w["counts"] = {k: counts[k] - prev_counts.get(k, 0) for k in counts}
            prev_counts = counts
            w["achieved_rate"] = round((w["sim_time_s"] - sim_prev) / (now - t_prev), 2)
            sim_prev = w["sim_time_s"]
            t_prev = now
            report["windows"].append(w)
            rss = " ".join(f"{n}={v['rss_mb']:.0f}MB/{v['cpu_pct']:.0f}%"
                           for n, v in w["nodes"].items())
            print(f"[soak] {w['wall_s']:6.0f} s wall, sim {w['sim_time_s']:7.1f} s "
                  f"(x{w['achieved_rate']:.2f}): det p95 {w['detector_latency_ms']['p95']} ms, "
                  f"ekf p95 {w['ekf_latency_ms']['p95']} ms, slam err max "
                  f"{w['slam_error_m']['max']} m, |e| max {w['tracking_error_max_m']} m "
                  f"(true, moving {w['true_error_moving_max_m']} m), "
                  f"map {w['map']['n']} ({w['map']['duplicates']} dup); {rss}", flush=True)
        report["died"] = died
        sup.stop()
        report["unclean_stops"] = sup.unclean_stops()
        report["warnings"] = {name: warning_counts(p.log_path.read_text(errors="replace"),
                                                   report.get("stack_up_epoch_s", 0.0))
                              for name, p in sup.processes.items()}
    report["wall_total_s"] = round(time.monotonic() - t_start, 1)
    report["duplicate_map_messages"] = sampler.duplicate_events
    report["statuses"] = sampler.statuses
    report["trajectory_time_s"] = sampler.trajectory_time_s
    report["worst_map"] = sampler.worst_map
    report["rods_passed"] = rods_passed(sampler.path, world, params_file)
    if bag.exists():
        try:
            report["bag"] = chunk_stats(bag)
        except Exception as exc:  # noqa: BLE001 - report, do not crash the soak
            report["bag"] = {"error": str(exc)}
        if not args.keep_bag:
            bag.unlink()
    return report


def rods_passed(path: list[tuple[int, float, float, float]], world: Any, params_file: Path
                ) -> int:
    """How many rods the AGV passed (``PASS_RANGE_M``, ``PASS_MARGIN_S``) on its true path."""
    from bringup import metrics as mt
    from bringup.report import SensorSetup

    if not path:
        return 0
    end_ns = path[-1][0] - int(PASS_MARGIN_S * 1e9)
    poses = np.array([p[1:] for p in path if p[0] <= end_ns]).reshape(-1, 3)
    sensor = SensorSetup.from_params_file(str(params_file))
    seen = mt.rods_in_view(poses, np.asarray(world.rod_positions, dtype=float),
                           laser_mount=sensor.mount, max_range_m=PASS_RANGE_M,
                           fov_rad=sensor.fov_rad,
                           segments=np.asarray(world.segments, dtype=float).reshape(-1, 4))
    return int(np.sum(seen))


def evaluate(report: dict[str, Any]) -> list[str]:
    """Failed checks (empty = pass); also fills report['summary']."""
    wins = report["windows"]
    fails: list[str] = []
    if report.get("interrupted"):
        fails.append("interrupted before the end")
    if report.get("died"):
        fails.append(f"stack failed: {report['died'].splitlines()[0]}")
    if report.get("unclean_stops"):
        fails.append(f"unclean stops: {report['unclean_stops']}")
    summary: dict[str, Any] = {"rss": {}, "latency": {}, "warnings_unexpected": {},
                               "warnings_load": {}}
    for node in report["nodes"]:
        g = rss_growth(wins, node)
        summary["rss"][node] = g
        if math.isfinite(g["growth_mb"]) and g["growth_mb"] > RSS_GROWTH_LIMIT_MB:
            fails.append(f"{node}: RSS grew {g['growth_mb']} MB (> {RSS_GROWTH_LIMIT_MB})")
    if len(wins) >= 2:
        for key in ("detector_latency_ms", "ekf_latency_ms"):
            first, last = wins[0][key]["p95"], wins[-1][key]["p95"]
            worst = max(w[key]["p95"] for w in wins)
            summary["latency"][key] = {"first_p95": first, "last_p95": last, "worst_p95": worst,
                                       "worst_max": max(w[key]["max"] for w in wins)}
            # growth, not noise: a backlog or a cost that grows moves the whole distribution,
            # while one window's p95 on 2 shared cores is its scheduler hiccups (it varies
            # 2-4x without a trend: 16.5 -> 35.3 ms in p95 with the p50 at 5.6 -> 8.7 ms on
            # an idle machine, tests/test_soak_evaluate.py). So the medians of the windows' p50 over
            # the first and the last third are compared (p95 reported beside them), and only
            # with at least DRIFT_MIN_PER_THIRD windows per third.
            k = max(1, len(wins) // 3)
            thirds = {}
            for q in ("p50", "p95"):
                thirds[q] = (float(np.median([w[key][q] for w in wins[:k]])),
                             float(np.median([w[key][q] for w in wins[-k:]])))
            early, late = thirds["p50"]
            judged = k >= DRIFT_MIN_PER_THIRD
            summary["latency"][key].update(
                first_third_p50=early, last_third_p50=late, first_third_p95=thirds["p95"][0],
                last_third_p95=thirds["p95"][1], drift_judged=judged)
            if judged and math.isfinite(early) and late > LATENCY_DRIFT * early + 2.0:
                fails.append(f"{key}: median latency drifted {early} -> {late} ms (medians "
                             "of the windows' p50, first and last third)")
    expect = report.get("expect", "track")
    summary["warnings_load"], summary["warnings_safety"], summary["warnings_unexpected"] = \
        classify_warnings(report.get("warnings", {}), expect)
    if summary["warnings_unexpected"]:
        fails.append(f"unexpected warnings: {summary['warnings_unexpected']}")
    if report["worst_map"]["duplicates"] or report["duplicate_map_messages"]:
        fails.append(f"duplicate landmarks: {report['worst_map']}")
    if report["worst_map"]["spurious"]:
        fails.append(f"spurious landmarks: {report['worst_map']}")
    if wins:
        summary["map_final"] = wins[-1]["map"]
        se = [w["slam_error_m"]["max"] for w in wins if math.isfinite(w["slam_error_m"]["max"])]
        te = [w["tracking_error_max_m"] for w in wins if math.isfinite(w["tracking_error_max_m"])]
        tm = [w["true_error_moving_max_m"] for w in wins]
        summary["slam_error_max_m"] = max(se) if se else math.nan
        summary["tracking_error_max_m"] = max(te) if te else math.nan
        summary["true_error_moving_max_m"] = max(tm) if tm else math.nan
        summary["trajectory_time_s"] = report.get("trajectory_time_s")
        overloaded = any(cause == "overload" for causes in report.get("warnings", {}).values()
                         for cause in causes)
        summary["overload_reported"] = overloaded
        if expect == "safe":
            if summary["true_error_moving_max_m"] > SAFE_MOVING_ERROR_M:
                fails.append(f"the AGV moved {summary['true_error_moving_max_m']} m from its "
                             f"reference (> {SAFE_MOVING_ERROR_M} m)")
            if not overloaded:
                fails.append("over capacity, but no node reported [overload]")
        else:
            # every rod passed is mapped (and, above, nothing else is, none twice)
            passed = report.get("rods_passed", len(report.get("rods", [])))
            summary["rods_passed"] = passed
            if summary["map_final"]["n"] < passed:
                fails.append(f"map {summary['map_final']['n']} landmarks for {passed} rods "
                             f"passed (of {len(report.get('rods', []))})")
            worst_e = max(summary["tracking_error_max_m"], summary["true_error_moving_max_m"])
            if not worst_e <= TRACK_ERROR_M:
                fails.append(f"tracking |e| up to {worst_e} m (> {TRACK_ERROR_M} m)")
            if not summary["slam_error_max_m"] <= TRACK_SLAM_ERROR_M:
                fails.append(f"SLAM error up to {summary['slam_error_max_m']} m "
                             f"(> {TRACK_SLAM_ERROR_M} m)")
        summary["achieved_rate"] = {"min": min(w["achieved_rate"] for w in wins),
                                    "mean": round(float(np.mean([w["achieved_rate"]
                                                                 for w in wins])), 2)}
        summary["sim_time_s"] = wins[-1]["sim_time_s"]
    summary["checks_failed"] = fails
    report["summary"] = summary
    return fails


def format_report(report: dict[str, Any]) -> str:
    """The report as text (what the soak prints and docs/results/soak.md holds)."""
    s = report["summary"]
    lines: list[str] = []
    lines.append(f"{report['duration_wall_s']:.0f} s wall at {report['rate']:g}x -> "
          f"{s.get('sim_time_s', 0):.0f} s sim (achieved x{s.get('achieved_rate', {}).get('mean')}"
          f", worst window x{s.get('achieved_rate', {}).get('min')})")
    lines.append(f"{'node':22s} {'RSS first':>10s} {'last':>8s} {'growth':>8s} {'MB/h':>8s}")
    for node, g in s["rss"].items():
        lines.append(f"{node:22s} {g['first_mb']:>10} {g['last_mb']:>8} {g['growth_mb']:>8} "
              f"{g['slope_mb_per_h']:>8}")
    for key, v in s["latency"].items():
        lines.append(f"{key}: p95 first {v['first_p95']} ms, last {v['last_p95']} ms, worst "
              f"{v['worst_p95']} ms, worst max {v['worst_max']} ms")
    lines.append(f"SLAM error max {s.get('slam_error_max_m')} m, tracking |e| max "
          f"{s.get('tracking_error_max_m')} m (tracker), true |e| while moving max "
          f"{s.get('true_error_moving_max_m')} m, final map {s.get('map_final')}")
    lines.append(f"trajectory time reached {s.get('trajectory_time_s')} s of "
          f"{report.get('trajectory_s')} s; overload reported: {s.get('overload_reported')}")
    lines.append(f"statuses seen: {report.get('statuses')}")
    lines.append(f"safety stops: {s.get('warnings_safety')}")
    lines.append(f"warnings (load, expected): {s['warnings_load']}")
    lines.append(f"warnings (unexpected): {s['warnings_unexpected']}")
    if report.get("bag"):
        lines.append(f"bag: {report['bag']}")
    lines.append("PASS" if not s["checks_failed"] else "FAIL: " + "; ".join(s["checks_failed"]))
    return "\n".join(lines)


def print_report(report: dict[str, Any]) -> None:
    print("\n=== soak report ===")
    print(format_report(report))


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=600.0, help="wall seconds (default 600)")
    ap.add_argument("--rate", type=float, default=SUSTAINED_RATE,
                    help=f"real_time_factor (default {SUSTAINED_RATE:g}: the highest rate this "
                         "2-core machine sustains with the recorder; 5 is over capacity, with "
                         "--expect safe)")
    ap.add_argument("--window", type=float, default=60.0, help="sampling window [s wall]")
    ap.add_argument("--report", default=None,
                    help="also write the report as a results page (docs/results/soak.md)")
    ap.add_argument("--out", default="out/soak")
    ap.add_argument("--params-file", default=str(sv.DEFAULT_PARAMS_FILE))
    ap.add_argument("--no-record", action="store_true", help="leave the recorder out")
    ap.add_argument("--keep-timeouts", action="store_true",
                    help="keep the stack's sim-time detection_latency_s / pose_timeout_s / "
                         "cmd_timeout_s (default: scaled by rate / 1.5, the demo's wall slack)")
    ap.add_argument("--keep-bag", action="store_true", help="keep <out>/soak.mcap")
    ap.add_argument("--expect", choices=("track", "safe"), default="track",
                    help="track (default): the machine keeps up, so |e| <= 10 cm, SLAM <= 3 cm, "
                         "map = every rod passed, no safety stop; safe: over capacity, so the AGV never "
                         "moves more than 0.3 m from its reference, the map stays clean and "
                         "the stack reports [overload]")
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--reevaluate", action="store_true",
                    help="judge the finished run in --out again (warnings recounted from its "
                         "logs from the stack-up time) without running anything")
    return ap.parse_args(argv)


def reevaluate(out: Path) -> dict[str, Any]:
    """The report of a finished run in ``out``, its warnings recounted from ``out/logs``
    (from the stack-up time; for a report without one, from the tracker's first command)."""
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    logs = {p.stem: p.read_text(errors="replace") for p in (out / "logs").glob("*.log")}
    since = report.get("stack_up_epoch_s")
    if since is None:
        first = re.search(r"^\[INFO\] \[(\d+\.\d+)\].*tracking from trajectory time",
                          logs.get("backstepping_tracker", ""), re.MULTILINE)
        since = float(first.group(1)) if first else 0.0
        report["stack_up_epoch_s"] = since
    report["warnings"] = {name: warning_counts(text, since) for name, text in logs.items()
                          if name in report["nodes"]}
    report["reevaluated"] = True
    return report


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if args.reevaluate:
        report = reevaluate(Path(args.out))
        fails = evaluate(report)
        print_report(report)
        (Path(args.out) / "report.json").write_text(json.dumps(report, indent=1, default=str)
                                                    + "\n", encoding="utf-8")
        return 1 if fails else 0
    try:
        with sv.sigterm_as_interrupt():
            report = run(args)
    except KeyboardInterrupt:
        print("[soak] interrupted", file=sys.stderr)
        return 130
    except sv.StackError as exc:
        print(f"[soak] FAILED: {exc}", file=sys.stderr)
        return 2
    fails = evaluate(report)
    print_report(report)
    path = Path(args.out) / "report.json"
    path.write_text(json.dumps(report, indent=1, default=str) + "\n", encoding="utf-8")
    print(f"[soak] report written to {path}")
    if args.report:
        from bench.results_page import write_page

        write_page(args.report, f"Soak at {report['rate']:g}x", "make soak",
                   f"```\n{format_report(report)}\n```")
        print(f"[soak] page: {args.report}")
    return 1 if fails else 0


if __name__ == "__main__":
    sys.exit(main())
