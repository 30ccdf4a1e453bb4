"""Figure + metrics of a run, from its MCAP bag (a live demo, a replay or an offline run).

    python bringup/report.py BAG [--world FILE] [--params-file stack.yaml] --out DIR
        [--tum DIR] [--wall-time S] [--check]

Writes ``DIR/figure.png`` — (a) the world (walls, boxes, rods), the reference, true and
SLAM paths, landmark truth vs estimates with their 2-σ ellipses (as /slam/markers
publishes them), like the paper's Fig. 4/6; (b) tracking error e1, e2, e3 (/tracking_error,
Eq. 3) and the true tracking and SLAM pose errors over time — ``DIR/metrics.json``, and
the TUM trajectories ``ground_truth.tum`` and ``slam.tum`` (in ``--tum DIR``, default the
output folder) for evo, then prints a summary. ``--check`` exits 3 when an accuracy target (metrics.TARGETS) is missed.
Metrics are defined in bringup/metrics.py.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

if not __package__:  # `python bringup/report.py`: the repo root makes `bringup` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bringup import metrics as mt  # noqa: E402
from bringup import tum  # noqa: E402

FloatArray = npt.NDArray[np.float64]

EXIT_TARGETS_MISSED = 3

TOPICS = ("/ground_truth", "/reference_pose", "/slam/odom", "/tracking_error",
          "/slam/landmarks", "/slam/markers", "/reference_path", "/slam/status")


@dataclass
class TimedPoses:
    """Stamped planar poses: t [s] (header stamps), (N, 3) x, y, yaw."""

    t: FloatArray = field(default_factory=lambda: np.zeros(0))
    poses: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))

    @classmethod
    def from_lists(cls, t: list[float], poses: list[FloatArray]) -> TimedPoses:
        order = np.argsort(np.asarray(t, dtype=float), kind="stable")
        tt = np.asarray(t, dtype=float)[order]
        pp = np.asarray(poses, dtype=float).reshape(-1, 3)[order]
        return cls(tt, pp)

    def __len__(self) -> int:
        return int(self.t.size)


@dataclass
class RunData:
    """What the report needs from a bag."""

    ground_truth: TimedPoses
    reference: TimedPoses
    slam: TimedPoses
    error_t: FloatArray  # /tracking_error stamps [s]
    error: FloatArray  # (N, 3) e1 [m], e2 [m], e3 [rad]
    landmarks: FloatArray  # (L, 2) last /slam/landmarks [m]
    ellipses: FloatArray  # (K, 5) x, y, width, height [m], angle [rad] from /slam/markers
    reference_path: FloatArray  # (P, 3) /reference_path, if recorded
    counts: dict[str, int]
    #: (N, 7) /slam/status odometry calibration: receive time [s], 3 scales, 3 sigmas
    calibration: FloatArray = field(default_factory=lambda: np.zeros((0, 7)))


def load_run(bag: str | Path) -> RunData:
    """Read the topics the report uses from ``bag`` (mcap_io), by header stamp."""
    from agv_msgs_py.conversions import (
        diagnostic_values,
        landmark_array_to_points,
        odometry_to_planar,
        path_to_array,
        pose_to_pose2d,
        stamp_to_sec,
    )
    from agv_msgs_py.mcap_io import deserialize, read_messages

    lists: dict[str, tuple[list[float], list[FloatArray]]] = {
        t: ([], []) for t in ("/ground_truth", "/reference_pose", "/slam/odom", "/tracking_error")}
    counts = {t: 0 for t in TOPICS}
    landmarks = np.zeros((0, 2))
    last_markers: Any = None
    ref_path = np.zeros((0, 3))
    calibration: list[list[float]] = []
    keys = [*mt.CALIBRATION_KEYS, *(f"{k}_sigma" for k in mt.CALIBRATION_KEYS)]
    for bm in read_messages(bag, TOPICS):
        counts[bm.topic] += 1
        msg = deserialize(bm)
        if bm.topic in ("/ground_truth", "/slam/odom"):
            if bm.type_name == "nav_msgs/msg/Odometry":
                odo = odometry_to_planar(msg)
                lists[bm.topic][0].append(odo.stamp_ns * 1e-9)
                lists[bm.topic][1].append(odo.pose)
            else:  # PoseStamped
                lists[bm.topic][0].append(stamp_to_sec(msg.header.stamp))
                lists[bm.topic][1].append(pose_to_pose2d(msg.pose))
        elif bm.topic == "/reference_pose":
            lists[bm.topic][0].append(stamp_to_sec(msg.header.stamp))
            lists[bm.topic][1].append(pose_to_pose2d(msg.pose))
        elif bm.topic == "/tracking_error":
            lists[bm.topic][0].append(stamp_to_sec(msg.header.stamp))
            lists[bm.topic][1].append(np.array([msg.vector.x, msg.vector.y, msg.vector.z]))
        elif bm.topic == "/slam/landmarks":
            landmarks = landmark_array_to_points(msg)
        elif bm.topic == "/slam/markers":
            last_markers = msg
        elif bm.topic == "/reference_path":
            ref_path = path_to_array(msg)
        elif bm.topic == "/slam/status":
            values = diagnostic_values(msg)
            if all(k in values for k in keys):
                calibration.append([bm.log_time_ns * 1e-9, *(float(values[k]) for k in keys)])
    et, ev = lists["/tracking_error"]
    order = np.argsort(np.asarray(et, dtype=float), kind="stable")
    return RunData(
        ground_truth=TimedPoses.from_lists(*lists["/ground_truth"]),
        reference=TimedPoses.from_lists(*lists["/reference_pose"]),
        slam=TimedPoses.from_lists(*lists["/slam/odom"]),
        error_t=np.asarray(et, dtype=float)[order],
        error=np.asarray(ev, dtype=float).reshape(-1, 3)[order],
        landmarks=landmarks,
        ellipses=marker_ellipses(last_markers),
        reference_path=ref_path,
        counts=counts,
        calibration=np.asarray(calibration, dtype=float).reshape(-1, 7),
    )


def marker_ellipses(markers: Any) -> FloatArray:
    """(K, 5) ellipses (x, y, width, height, angle) of the flat covariance cylinders.

    ``agv_msgs_py.conversions.make_landmark_markers`` draws each n-σ ellipse as a flat
    cylinder (namespace ``*_cov``): full axes in scale.x / scale.y, orientation as yaw.
    """
    from agv_msgs_py.conversions import pose_to_pose2d

    if markers is None:
        return np.zeros((0, 5))
    rows = []
    for m in markers.markers:
        if m.ns.endswith("_cov") and m.action == m.ADD:
            x, y, yaw = pose_to_pose2d(m.pose)
            rows.append([x, y, m.scale.x, m.scale.y, yaw])
    return np.asarray(rows, dtype=float).reshape(-1, 5)


@dataclass(frozen=True)
class SensorSetup:
    """Laser mount (base_link) and field of view, from the stack YAML or the defaults."""

    mount: tuple[float, float, float]
    fov_rad: float
    #: true (left radius, right radius, separation) / nominal of the simulated body
    true_scales: tuple[float, float, float] = (1.0, 1.0, 1.0)

    @classmethod
    def from_params_file(cls, path: str | None) -> SensorSetup:
        """The simulated laser of the ``agv_sim`` section (its true mount), else the defaults."""
        from agv_hw_sim.sim_core import SimConfig
        from agv_msgs_py.config import config_from_mapping

        p: dict[str, Any] = {}
        if path:
            from bringup.supervisor import load_stack

            p = load_stack(path).get("agv_sim", {})
        sim = config_from_mapping(SimConfig, p, strict=False)
        g = sim.true_geometry
        return cls(sim.true_robot.laser_mount_pose, sim.laser.fov_rad,
                   (g.left_wheel_radius_scale, g.right_wheel_radius_scale,
                    g.wheel_separation_scale))


def compute_metrics(run: RunData, rods_xy: FloatArray, segments: FloatArray,
                    sensor: SensorSetup, *, skip_s: float = 5.0, range_m: float = 8.0,
                    gate_m: float = 0.5, world: Any = None) -> dict[str, Any]:
    """The metrics dict written to metrics.json (see bringup/metrics.py); with ``world``
    also the map landmarks on its clutter (posts, table legs, walker paths)."""
    gt, ref, slam = run.ground_truth, run.reference, run.slam
    track = mt.tracking_errors(ref.t, ref.poses, gt.t, gt.poses, skip_s=skip_s)
    slam_err = mt.pose_errors_vs_truth(slam.t, slam.poses, gt.t, gt.poses)
    match = mt.match_landmarks(run.landmarks, rods_xy, gate_m=gate_m)
    in_fov = mt.rods_in_view(gt.poses, rods_xy, laser_mount=sensor.mount, max_range_m=range_m,
                             fov_rad=sensor.fov_rad)
    visible = mt.rods_in_view(gt.poses, rods_xy, laser_mount=sensor.mount,
                              max_range_m=range_m, fov_rad=sensor.fov_rad, segments=segments)
    lm = mt.landmark_summary(match, passed=visible)
    lm["within_range_fov_ignoring_occlusion"] = int(in_fov.sum())
    lm["range_m"] = range_m
    lm["gate_m"] = gate_m
    if world is not None:
        on_clutter = mt.clutter_landmarks(run.landmarks, world.posts,
                                          [w.path for w in world.walkers])
        lm["on_clutter"] = int(on_clutter.size)
        lm["on_clutter_xy"] = run.landmarks[on_clutter].round(3).tolist()
    e = run.error
    keep = run.error_t >= (ref.t[0] + skip_s if len(ref) else -math.inf)
    t_span = [float(x) for x in (gt.t[0], gt.t[-1])] if len(gt) else [math.nan, math.nan]
    return {
        "tracking": {**track.summary(), "skip_s": skip_s,
                     "e1_rmse_m": mt.rmse(e[keep, 0]), "e2_rmse_m": mt.rmse(e[keep, 1]),
                     "e3_rmse_rad": mt.rmse(e[keep, 2]),
                     "trajectory_start_s": float(ref.t[0]) if len(ref) else math.nan},
        "slam_pose": slam_err.summary(),
        "landmarks": lm,
        "odometry_calibration": mt.calibration_summary(
            run.calibration[:, 0], run.calibration[:, 1:4], run.calibration[:, 4:7],
            sensor.true_scales),
        "sim_time_s": t_span[1] - t_span[0],
        "messages": dict(run.counts),
    }


def json_safe(obj: Any) -> Any:
    """NaN/inf → None (strict JSON), numpy scalars → Python."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(float(obj)) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _nice_scale(sizes: FloatArray, target_m: float) -> float:
    """Magnification 1, 2, 5, 10, ... making the median ellipse about ``target_m`` wide."""
    med = float(np.median(sizes)) if sizes.size else 0.0
    if med <= 0.0 or med >= target_m:
        return 1.0
    want = target_m / med
    for k in (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000):
        if k >= want:
            return float(k)
    return 1000.0


def make_figure(run: RunData, world: Any, metrics: dict[str, Any], path: str | Path,
                title: str = "") -> None:
    """figure.png: (a) map and paths, (b) tracking and SLAM errors over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle, Ellipse, Rectangle

    fig = plt.figure(figsize=(16, 7.6), dpi=110)
    gs = fig.add_gridspec(3, 2, width_ratios=[1.5, 1.0], hspace=0.22, wspace=0.13,
                          left=0.045, right=0.985, top=0.93, bottom=0.17)
    ax = fig.add_subplot(gs[:, 0])
    segs = np.asarray(world.segments).reshape(-1, 4)
    ax.add_collection(LineCollection(list(segs.reshape(-1, 2, 2)), colors="0.35", linewidths=2.0,
                                     label="walls / boxes"))
    rods = np.asarray(world.rod_positions).reshape(-1, 2)
    ax.scatter(rods[:, 0], rods[:, 1], s=55, facecolors="none", edgecolors="k", linewidths=1.3,
               label=f"rods, truth ({len(rods)})", zorder=4)
    posts = np.asarray(getattr(world, "posts", np.zeros((0, 3)))).reshape(-1, 3)
    for i, (x, y, d) in enumerate(posts):
        ax.add_patch(Circle((x, y), 0.5 * d, fc="0.55", ec="0.3", lw=0.8, zorder=2,
                            label=f"clutter: legs, posts ({len(posts)})" if i == 0 else None))
    for i, w in enumerate(getattr(world, "walkers", ())):
        p = np.asarray(w.path)
        ax.plot(p[:, 0], p[:, 1], color="tab:purple", lw=6, alpha=0.25, solid_capstyle="round",
                label="walking person's path" if i == 0 else None)
    if run.reference_path.size:
        ax.plot(run.reference_path[:, 0], run.reference_path[:, 1], color="0.6", lw=5, alpha=0.35,
                solid_capstyle="round", label="reference path")
    if len(run.reference):
        ax.plot(run.reference.poses[:, 0], run.reference.poses[:, 1], "--", color="tab:green",
                lw=1.3, label="reference")
    if len(run.ground_truth):
        gt = run.ground_truth.poses
        ax.plot(gt[:, 0], gt[:, 1], color="tab:blue", lw=1.4, label="true path")
        x0, y0, th0 = gt[0]
        c, s = math.cos(th0), math.sin(th0)
        from agv_msgs_py.robot import LENGTH_M, WIDTH_M

        corner = (x0 - c * LENGTH_M / 2 + s * WIDTH_M / 2, y0 - s * LENGTH_M / 2 - c * WIDTH_M / 2)
        ax.add_patch(Rectangle(corner, LENGTH_M, WIDTH_M, angle=math.degrees(th0),
                               fill=False, ec="tab:blue", lw=1.0, ls=":", label="AGV at start"))
    if len(run.slam):
        sp = run.slam.poses
        ax.plot(sp[:, 0], sp[:, 1], ":", color="tab:red", lw=1.6, label="SLAM estimate")
    if run.landmarks.size:
        ax.scatter(run.landmarks[:, 0], run.landmarks[:, 1], marker="+", s=70, color="tab:red",
                   linewidths=1.4, label=f"landmarks, SLAM ({len(run.landmarks)})", zorder=5)
    if run.ellipses.size:
        k = _nice_scale(run.ellipses[:, 2], 0.35)
        for i, (x, y, w, h, ang) in enumerate(run.ellipses):
            ax.add_patch(Ellipse((x, y), k * w, k * h, angle=math.degrees(ang), fill=True,
                                 fc=(1.0, 0.55, 0.0, 0.25), ec="tab:orange", lw=1.0, zorder=3,
                                 label=(f"2σ ellipse ×{k:g}" if k != 1 else "2σ ellipse")
                                 if i == 0 else None))
    x_min, y_min, x_max, y_max = world.bounds()
    pad = 0.6
    ax.set_xlim(x_min - pad, x_max + pad)
    ax.set_ylim(y_min - pad, y_max + pad)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    tr, sl, lm = metrics["tracking"], metrics["slam_pose"], metrics["landmarks"]
    ax.set_title(f"(a) map: tracking RMSE {_cm(tr['rmse_m'])}, SLAM pose RMSE "
                 f"{_cm(sl['rmse_m'])}, landmark RMSE {_cm(lm['rmse_m'])}, mapped "
                 f"{lm['mapped']}/{lm['in_world']}", fontsize=10)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), fontsize=8, ncol=5,
              frameon=False)
    cal = metrics.get("odometry_calibration") or {}
    if cal:
        rows = ["odometry calibration (× nominal)"]
        for n in ("left_radius", "right_radius", "separation"):
            true = f", true {cal[n + '_true']:.4f}" if n + "_true" in cal else ""
            rows.append(f"{n.replace('_', ' ')}: {cal[n]:.4f} ± {cal[n + '_sigma']:.4f}{true}")
        ax.text(0.01, 0.01, "\n".join(rows), transform=ax.transAxes, fontsize=7.5,
                va="bottom", ha="left", family="monospace",
                bbox={"fc": "white", "ec": "0.6", "alpha": 0.85})

    t0 = float(run.reference.t[0]) if len(run.reference) else (
        float(run.ground_truth.t[0]) if len(run.ground_truth) else 0.0)
    skip = float(tr.get("skip_s", 5.0))
    axes = [fig.add_subplot(gs[i, 1]) for i in range(3)]
    for a in axes[1:]:
        a.sharex(axes[0])
    te = run.error_t - t0
    axes[0].plot(te, 100 * run.error[:, 0], lw=1.0, label="e1 (along)")
    axes[0].plot(te, 100 * run.error[:, 1], lw=1.0, label="e2 (lateral)")
    axes[0].set_ylabel("[cm]")
    axes[0].set_title("(b) tracking error of the controller (Eq. 3, vs its pose input)",
                      fontsize=10)
    axes[1].plot(te, np.degrees(run.error[:, 2]), lw=1.0, color="tab:purple", label="e3 (heading)")
    axes[1].set_ylabel("[deg]")
    track = mt.tracking_errors(run.reference.t, run.reference.poses, run.ground_truth.t,
                               run.ground_truth.poses, skip_s=0.0)
    slam_err = mt.pose_errors_vs_truth(run.slam.t, run.slam.poses, run.ground_truth.t,
                                       run.ground_truth.poses)
    axes[2].plot(track.t - t0, 100 * track.position_m, lw=1.0, color="tab:blue",
                 label="|true − reference|")
    axes[2].plot(slam_err.t - t0, 100 * slam_err.position_m, lw=1.0, color="tab:red",
                 label="|SLAM − true|")
    axes[2].set_ylabel("[cm]")
    axes[2].set_title("true tracking error and SLAM pose error (vs /ground_truth)", fontsize=9,
                      loc="left")
    axes[2].set_xlabel("sim time since the first reference [s] (includes pauses)")
    for a in axes:
        a.axvspan(min(0.0, float(te.min()) if te.size else 0.0), skip, color="0.85", alpha=0.5,
                  lw=0)
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    for a in axes[:2]:
        plt.setp(a.get_xticklabels(), visible=False)
    axes[0].text(0.01, 0.95, f"first {skip:g} s (shaded) not in the tracking RMSE",
                 transform=axes[0].transAxes, fontsize=7.5, va="top", color="0.3")
    if title:
        fig.suptitle(title, fontsize=12)
    fig.savefig(path)
    plt.close(fig)


def _cm(v: Any) -> str:
    return f"{100 * v:.1f} cm" if isinstance(v, (int, float)) and math.isfinite(v) else "n/a"


def format_summary(m: dict[str, Any]) -> str:
    """A few lines for the terminal."""
    tr, sl, lm = m["tracking"], m["slam_pose"], m["landmarks"]
    lines = [
        (f"tracking (true vs reference, after {tr['skip_s']:g} s): RMSE {_cm(tr['rmse_m'])}, "
        f"max {_cm(tr['max_m'])} over {tr['samples']} samples"),
        (f"SLAM pose vs truth: RMSE {_cm(sl['rmse_m'])}, max {_cm(sl['max_m'])}, yaw RMSE "
        f"{math.degrees(sl['yaw_rmse_rad']) if sl['samples'] else math.nan:.2f} deg"),
        (f"landmarks: RMSE {_cm(lm['rmse_m'])}, mapped {lm['mapped']}/{lm['in_world']} in the "
        f"world, {lm.get('passed_mapped', '?')}/{lm.get('passed_within_range', '?')} of the rods "
        f"within {lm['range_m']:g} m in view; duplicates {lm['duplicates']}, spurious "
        f"{lm['spurious']}" + (f", on clutter {lm['on_clutter']}" if "on_clutter" in lm
                                else "")),
        f"sim time {m['sim_time_s']:.1f} s" + (f", wall time {m['wall_time_s']:.1f} s"
                                               if m.get("wall_time_s") else ""),
    ]
    cal = m.get("odometry_calibration") or {}
    if cal:
        parts = []
        for n in ("left_radius", "right_radius", "separation"):
            true = f" (true {cal[n + '_true']:.4f})" if n + "_true" in cal else ""
            parts.append(f"{n.replace('_', ' ')} {cal[n]:.4f} ± {cal[n + '_sigma']:.4f}{true}")
        lines.insert(3, "odometry calibration (scale of the nominal): " + ", ".join(parts))
    return "\n".join(lines)


def results_table(m: dict[str, Any]) -> str:
    """The demo targets as a Markdown table: metric, measured, target."""
    tr, sl, lm, tg = m["tracking"], m["slam_pose"], m["landmarks"], m["targets"]

    def cm(v: Any) -> str:
        return f"{100 * v:.2f} cm" if isinstance(v, (int, float)) and math.isfinite(v) else "n/a"

    def limit(key: str) -> str:
        return f"≤ {100 * tg[key]:g} cm"

    rods = (f"{lm.get('passed_mapped', '?')} / {lm.get('passed_within_range', '?')}, "
            f"{lm['duplicates']} duplicates, {lm['spurious']} spurious")
    rows = [
        ("tracking RMSE, true pose vs reference", cm(tr["rmse_m"]), limit("tracking_rmse_m")),
        ("tracking max", cm(tr["max_m"]), limit("tracking_max_m")),
        ("SLAM pose RMSE vs ground truth", cm(sl["rmse_m"]), limit("slam_rmse_m")),
        ("landmark RMSE", cm(lm["rmse_m"]), limit("landmark_rmse_m")),
        (f"rods passed within {lm['range_m']:g} m, mapped exactly once", rods, "all"),
    ]
    lines = ["| metric | measured | target |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(lines)


TUM_GROUND_TRUTH = "ground_truth.tum"
TUM_SLAM = "slam.tum"


def export_tum(run: RunData, tum_dir: str | Path) -> dict[str, Any]:
    """``ground_truth.tum`` (every /ground_truth pose) and ``slam.tum`` (one /slam/odom pose
    per stamp, the last published: the correction where a prediction came first) in
    ``tum_dir``; returns what metrics.json records about them.

    ``slam_ape_rmse_m`` is :func:`bringup.metrics.pose_errors_vs_truth` on exactly the
    exported poses: what ``evo_ape tum ground_truth.tum slam.tum`` reports (docs/bag_io.md).
    """
    d = Path(tum_dir)
    d.mkdir(parents=True, exist_ok=True)
    gt = run.ground_truth
    slam_t, slam_p = tum.last_pose_per_stamp(run.slam.t, run.slam.poses)
    n_gt = tum.write_tum(d / TUM_GROUND_TRUTH, gt.t, gt.poses)
    n_slam = tum.write_tum(d / TUM_SLAM, slam_t, slam_p)
    err = mt.pose_errors_vs_truth(slam_t, slam_p, gt.t, gt.poses)
    return {"dir": str(d), "ground_truth": TUM_GROUND_TRUTH, "slam": TUM_SLAM,
            "ground_truth_poses": n_gt, "slam_poses": n_slam,
            "slam_ape_rmse_m": mt.rmse(err.position_m),
            "slam_ape_samples": int(np.isfinite(err.position_m).sum())}


def report(bag: str | Path, out_dir: str | Path, *, world_file: str | None = None,
           params_file: str | None = None, wall_time_s: float | None = None,
           title: str = "", tum_dir: str | Path | None = None) -> dict[str, Any]:
    """Read ``bag``, write figure.png, metrics.json and the TUM trajectories (into
    ``tum_dir``, default ``out_dir``); return the metrics."""
    from agv_hw_sim.world import default_world, load_world

    world = load_world(world_file) if world_file else default_world()
    run = load_run(bag)
    if not len(run.ground_truth):
        raise mt.MetricsError(f"{bag}: no /ground_truth messages: nothing to compare against")
    sensor = SensorSetup.from_params_file(params_file)
    m = compute_metrics(run, np.asarray(world.rod_positions), np.asarray(world.segments), sensor,
                        world=world)
    m["wall_time_s"] = wall_time_s
    m["bag"] = str(bag)
    m["world"] = world_file or "default (agv_hw_sim/worlds/default_world.yaml)"
    m["targets"] = dict(mt.TARGETS)
    m["targets_missed"] = mt.check_targets(m)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    m["tum"] = export_tum(run, out if tum_dir is None else tum_dir)
    (out / "metrics.json").write_text(json.dumps(json_safe(m), indent=2) + "\n", encoding="utf-8")
    make_figure(run, world, m, out / "figure.png", title=title)
    return m


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", help="MCAP file")
    ap.add_argument("--out", required=True,
                    help="output folder (figure.png, metrics.json, TUM trajectories)")
    ap.add_argument("--tum", default=None, metavar="DIR",
                    help=f"folder for the TUM trajectories {TUM_GROUND_TRUTH} and {TUM_SLAM} "
                    "(default: the output folder)")
    ap.add_argument("--world", default=None, help="world YAML (default: the built-in hall)")
    ap.add_argument("--params-file", default=None,
                    help="stack YAML, for the laser mount and field of view")
    ap.add_argument("--wall-time", type=float, default=None, help="wall time of the run [s]")
    ap.add_argument("--title", default="")
    ap.add_argument("--check", action="store_true",
                    help=f"exit {EXIT_TARGETS_MISSED} if an accuracy target is missed")
    args = ap.parse_args(argv)
    from agv_msgs_py.mcap_io import McapError

    try:
        m = report(args.bag, args.out, world_file=args.world, params_file=args.params_file,
                   wall_time_s=args.wall_time, title=args.title, tum_dir=args.tum)
    except (McapError, mt.MetricsError, OSError, ValueError) as exc:
        print(f"report: {exc}", file=sys.stderr)
        return 1
    print(format_summary(m))
    tum_dir = Path(m["tum"]["dir"])
    print(f"wrote {Path(args.out) / 'figure.png'}, {Path(args.out) / 'metrics.json'}, "
          f"{tum_dir / TUM_GROUND_TRUTH} and {tum_dir / TUM_SLAM}")
    if m["targets_missed"]:
        print("targets missed: " + "; ".join(m["targets_missed"]))
        return EXIT_TARGETS_MISSED if args.check else 0
    print("all accuracy targets met")
    return 0


if __name__ == "__main__":
    sys.exit(main())
