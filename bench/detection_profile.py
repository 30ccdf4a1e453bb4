"""The detection profile of the landmark evidence model, measured: Pd and Pf per range bin.

    python -m bench.detection_profile [--seeds 3] [--report docs/results/detection_profile.md]
    make detection-profile

Per range bin of the params file's ``landmarks.range_edges_m``:

- ``Pd``: of the looks at a true landmark that the filter's visibility rule predicts visible
  (in the field of view and the profile's ranges, not occluded by a nearer landmark), the
  share in which a detection lies within ``MATCH_RADIUS_M`` of it;
- ``Pf``: the probability that a look at a place with no landmark finds a detection within
  ``tentative_radius_m`` of it: the detections of the bin near no true landmark (clutter
  taken for a rod, a leg; on MRCLAM not the other robots, which are landmarks that move)
  per scan and per m² of the bin's field of view (``visibility_half_fov_rad · (r₂² − r₁²)``)
  give a clutter density λ, and ``Pf lone = 1 − exp(−λ π ρ²)`` (Poisson clutter, ρ the
  radius). These go to ``false_probability``.
- ``Pc``: where the world has clutter objects (table legs, posts: sim only), the share of
  looks at one (the same visibility rule) that find a detection on it, for the most
  rod-like object (the highest share, each from ``MIN_OBJECT_LOOKS`` looks in the bin):
  ``clutter_probability``. A hit is evidence of a rod against clutter only by how much
  likelier a rod gives it, and where the detector resolves a rod from clutter (near) a
  miss counts against.

- the *miss memory*: over pairs of looks at the same landmark (detection sets with at
  least one detection, as the consistency monitor counts them; ``LAGS`` looks apart),
  P(hit | the earlier look missed) against P(hit) per gap between the looks; the look interval of the lost test
  (``consistency.look_interval_s``) is the shortest gap at which a miss no longer
  predicts the next look (:func:`miss_memory`: within ``MEMORY_TOLERANCE`` of P(hit)).

Sources: the simulator's laser and the detector along the in-process closed loop (the
default hall with ``bringup/stack.yaml``, the hard hall with ``--profile hard``; true poses,
no estimate involved), and MRCLAM Dataset 1 (the five robots' camera against the Vicon
truth and the surveyed landmarks; the barcodes are not used). The values go into
``landmarks.detection_probability`` / ``false_probability`` of each params file.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

if not __package__:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

#: A detection this close to a true landmark (or clutter object) is of it [m].
MATCH_RADIUS_M = 0.15
#: MRCLAM: a detection this close to another robot's true position is of that robot [m].
ROBOT_RADIUS_M = 0.3
ROOT = Path(__file__).resolve().parents[1]
#: A clutter object's share in a bin counts from this many looks at it there.
MIN_OBJECT_LOOKS = 50
#: Gaps between two looks at a landmark [s], the bins of the miss memory.
GAP_EDGES_S = (0.0, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, math.inf)
#: Pairs of looks k looks apart at the same landmark (a 25 Hz laser's are 40 ms apart).
LAGS = (1, 2, 3, 5, 8, 12, 20, 30, 50, 80, 120, 200, 300, 500, 800, 1250)
#: A gap bin judges the memory from this many pairs of looks after a miss.
MIN_PAIRS = 30
#: A miss no longer predicts the next look once P(hit | miss before) is this close to P(hit).
MEMORY_TOLERANCE = 0.1


def miss_memory(ids: np.ndarray, times_s: np.ndarray, hits: np.ndarray,
                gap_edges_s: Sequence[float] = GAP_EDGES_S
                ) -> tuple[list[tuple[float, float, int, float, float]], float, float]:
    """Rows (gap from, to [s], pairs of looks at one landmark ``LAGS`` looks apart, P(hit |
    hit before), P(hit | miss before)), P(hit),
    and the miss memory [s]: the lower edge of the first gap bin (of those with
    ``MIN_PAIRS`` pairs after a miss) whose P(hit | miss before) is within
    ``MEMORY_TOLERANCE`` of P(hit) (the last edge if none).

    ``ids``, ``times_s``, ``hits``: one entry per look (landmark, time, detected)."""
    order = np.lexsort((times_s, ids))
    i, t, h = ids[order], times_s[order], hits[order].astype(bool)
    parts = []
    for k in LAGS:  # a look and the k-th later look at the same landmark
        if k >= i.size:
            break
        same = i[k:] == i[:-k]
        parts.append(((t[k:] - t[:-k])[same], h[:-k][same], h[k:][same]))
    dt = np.concatenate([a for a, _, _ in parts]) if parts else np.zeros(0)
    prev = np.concatenate([b for _, b, _ in parts]) if parts else np.zeros(0, bool)
    cur = np.concatenate([c for _, _, c in parts]) if parts else np.zeros(0, bool)
    p_hit = float(h.mean()) if h.size else math.nan
    rows = []
    ok = []
    for lo, hi in zip(gap_edges_s[:-1], gap_edges_s[1:], strict=True):
        m = (dt >= lo) & (dt < hi)
        after_hit, after_miss = cur[m & prev], cur[m & ~prev]
        ph = float(after_hit.mean()) if after_hit.size else math.nan
        pm = float(after_miss.mean()) if after_miss.size else math.nan
        rows.append((float(lo), float(hi), int(m.sum()), ph, pm))
        if after_miss.size >= MIN_PAIRS:
            ok.append((float(lo), abs(pm - p_hit) <= MEMORY_TOLERANCE))
    memory = next((lo for lo, good in ok if good), float(gap_edges_s[-2]))
    return rows, p_hit, memory


def profile_counts(edges: np.ndarray, looks_r: np.ndarray, looks_hit: np.ndarray,
                   false_r: np.ndarray, n_scans: int, half_fov_rad: float,
                   radius_m: float, clutter_r: np.ndarray | None = None,
                   clutter_hit: np.ndarray | None = None,
                   clutter_id: np.ndarray | None = None) -> dict[str, list[float]]:
    """Pd, Pf and the look counts per bin from the looks' ranges and outcomes, the ranges of
    the detections near no landmark in ``n_scans`` scans, the field of view, the radius
    of a place and the looks at the world's clutter objects (see the module's docstring)."""
    k = edges.size - 1
    looks = np.histogram(looks_r, edges)[0]
    hits = np.histogram(looks_r[looks_hit], edges)[0]
    false = np.histogram(false_r, edges)[0]
    area = half_fov_rad * (edges[1:] ** 2 - edges[:-1] ** 2)  # [m²] per bin
    density = false / (max(n_scans, 1) * area)  # [1/m² per scan]
    pd = [float(hits[i] / looks[i]) if looks[i] else math.nan for i in range(k)]
    pf_lone = 1.0 - np.exp(-density * math.pi * radius_m ** 2)
    pf_clutter = np.zeros(k)
    clutter_looks = np.zeros(k, dtype=int)
    if clutter_r is not None and clutter_hit is not None and clutter_r.size:
        clutter_looks = np.histogram(clutter_r, edges)[0]
        ids = clutter_id if clutter_id is not None else np.zeros(clutter_r.size, dtype=int)
        for obj in np.unique(ids):  # the most rod-like object: its share per bin
            mine = ids == obj
            n_obj = np.histogram(clutter_r[mine], edges)[0]
            h_obj = np.histogram(clutter_r[mine & clutter_hit], edges)[0]
            share = np.where(n_obj >= MIN_OBJECT_LOOKS, h_obj / np.maximum(n_obj, 1), 0.0)
            pf_clutter = np.maximum(pf_clutter, share)
    return {"pd": pd, "pf": pf_lone.tolist(), "looks": looks.tolist(),
            "false": false.tolist(), "scans": [n_scans] * k, "pc": pf_clutter.tolist(),
            "clutter_looks": clutter_looks.tolist()}


def _sim_profile(profile: str, seeds: int, edges: np.ndarray) -> dict[str, Any]:
    from agv_slam.association import predicted_visible
    from bringup import closed_loop as cl

    setup = cl.load_setup(profile=profile)
    slam = setup.slam
    looks_r: list[np.ndarray] = []
    looks_hit: list[np.ndarray] = []
    false_r: list[np.ndarray] = []
    clutter_r: list[np.ndarray] = []
    clutter_hit: list[np.ndarray] = []
    clutter_id: list[np.ndarray] = []
    look_id: list[np.ndarray] = []  # miss memory: (run, rod), time, hit per look
    look_t: list[np.ndarray] = []
    look_hit: list[np.ndarray] = []
    run = [0]
    original = cl._Loop._scan_now

    def instrumented(self: Any, t_ns: int) -> None:
        original(self, t_ns)
        sim = self.sim
        ranges = self._scan.ranges
        if ranges.size == 0:
            return
        from agv_slam.scan_landmarks import landmarks_in_scan

        pts = landmarks_in_scan(self._scan, self.setup.detector).points
        x, y, th = sim.pose
        mx, my, myaw = self.setup.sim.true_robot.laser_mount_pose
        lx = x + math.cos(th) * mx - math.sin(th) * my
        ly = y + math.sin(th) * mx + math.cos(th) * my
        lth = th + myaw
        rods = np.asarray(self.setup.world.rod_positions, dtype=float)
        dx, dy = rods[:, 0] - lx, rods[:, 1] - ly
        c, s = math.cos(lth), math.sin(lth)
        rl = np.column_stack([c * dx + s * dy, -s * dx + c * dy])  # rods in the laser frame
        zhat = np.column_stack([np.hypot(rl[:, 0], rl[:, 1]), np.arctan2(rl[:, 1], rl[:, 0])])
        vis = predicted_visible(zhat, float(edges[-1]), slam.landmarks.half_fov_rad,
                                slam.landmarks.occlusion_radius_m, float(edges[0]))
        if pts.shape[0]:
            d = np.hypot(*(rl[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
            hit = d.min(axis=1) < MATCH_RADIUS_M
            lone = d.min(axis=0) >= MATCH_RADIUS_M
            false_r.append(np.hypot(pts[lone, 0], pts[lone, 1]))
        else:
            hit = np.zeros(rods.shape[0], dtype=bool)
        looks_r.append(zhat[vis, 0])
        looks_hit.append(hit[vis])
        if pts.shape[0]:
            seen = np.flatnonzero(vis)
            look_id.append(run[0] * 100_000 + seen)
            look_t.append(np.full(seen.size, t_ns * 1e-9))
            look_hit.append(hit[vis])
        posts = np.asarray(self.setup.world.posts, dtype=float).reshape(-1, 3)
        if posts.shape[0]:
            qx, qy = posts[:, 0] - lx, posts[:, 1] - ly
            ql = np.column_stack([c * qx + s * qy, -s * qx + c * qy])
            qhat = np.column_stack([np.hypot(ql[:, 0], ql[:, 1]),
                                    np.arctan2(ql[:, 1], ql[:, 0])])
            qvis = predicted_visible(qhat, float(edges[-1]), slam.landmarks.half_fov_rad,
                                     slam.landmarks.occlusion_radius_m, float(edges[0]))
            qhit = (np.hypot(*(ql[:, None, :] - pts[None, :, :]).transpose(2, 0, 1)).min(axis=1)
                    < MATCH_RADIUS_M) if pts.shape[0] else np.zeros(posts.shape[0], dtype=bool)
            clutter_r.append(qhat[qvis, 0])
            clutter_hit.append(qhit[qvis])
            clutter_id.append(np.flatnonzero(qvis))

    cl._Loop._scan_now = instrumented  # type: ignore[method-assign]
    try:
        for seed in range(seeds):
            run[0] = seed
            cl.run_closed_loop(cl.seeded_setup(setup, seed))
    finally:
        cl._Loop._scan_now = original  # type: ignore[method-assign]
    return _with_memory(np.concatenate(look_id), np.concatenate(look_t),
                        np.concatenate(look_hit)) | profile_counts(edges, np.concatenate(looks_r), np.concatenate(looks_hit),
                          np.concatenate(false_r) if false_r else np.zeros(0), len(looks_r),
                          slam.landmarks.half_fov_rad, slam.landmarks.tentative_radius_m,
                          np.concatenate(clutter_r) if clutter_r else np.zeros(0),
                          np.concatenate(clutter_hit) if clutter_hit else np.zeros(0, bool),
                          np.concatenate(clutter_id) if clutter_id else np.zeros(0, int))


def _mrclam_profile(edges: np.ndarray, half_fov_rad: float, occlusion_radius_m: float,
                    radius_m: float) -> dict[str, Any]:
    from agv_slam.association import predicted_visible
    from agv_slam.mrclam import load_landmarks, load_robot
    from bench.mrclam_stats import DEFAULT_DATASET, interp_pose, wrap

    _, lm_xy = load_landmarks(DEFAULT_DATASET)
    recs = {k: load_robot(DEFAULT_DATASET, k) for k in range(1, 6)}
    looks_r, looks_hit, false_r = [], [], []
    look_id, look_t, look_hit = [], [], []
    for k, rec in recs.items():
        stamps = np.array([d.stamp_ns for d in rec.detections])
        fp = interp_pose(stamps, rec.truth_stamps_ns, rec.truth_poses)
        others = {o: interp_pose(stamps, recs[o].truth_stamps_ns, recs[o].truth_poses)
                  for o in recs if o != k}
        for i, det in enumerate(rec.detections):
            x, y, th = fp[i]
            dx, dy = lm_xy[:, 0] - x, lm_xy[:, 1] - y
            zhat = np.column_stack([np.hypot(dx, dy), wrap(np.arctan2(dy, dx) - th)])
            vis = predicted_visible(zhat, float(edges[-1]), half_fov_rad, occlusion_radius_m,
                                    float(edges[0]))
            p = det.points
            w = np.column_stack([x + math.cos(th) * p[:, 0] - math.sin(th) * p[:, 1],
                                 y + math.sin(th) * p[:, 0] + math.cos(th) * p[:, 1]])
            d = np.hypot(*(lm_xy[:, None, :] - w[None, :, :]).transpose(2, 0, 1))
            hit = d.min(axis=1) < MATCH_RADIUS_M * 3.0 if w.shape[0] else np.zeros(len(lm_xy), bool)
            if w.shape[0]:
                near_lm = d.min(axis=0) < MATCH_RADIUS_M * 3.0
                near_rob = np.zeros(w.shape[0], dtype=bool)
                for po in others.values():
                    near_rob |= np.hypot(w[:, 0] - po[i, 0], w[:, 1] - po[i, 1]) < ROBOT_RADIUS_M
                lone = ~near_lm & ~near_rob
                false_r.append(np.hypot(p[lone, 0], p[lone, 1]))
            looks_r.append(zhat[vis, 0])
            looks_hit.append(hit[vis])
            if w.shape[0]:
                seen = np.flatnonzero(vis)
                look_id.append(k * 100_000 + seen)
                look_t.append(np.full(seen.size, stamps[i] * 1e-9))
                look_hit.append(hit[vis])
    return _with_memory(np.concatenate(look_id), np.concatenate(look_t),
                        np.concatenate(look_hit)) | profile_counts(
        edges, np.concatenate(looks_r), np.concatenate(looks_hit), np.concatenate(false_r),
        len(looks_r), half_fov_rad, radius_m)


def _with_memory(ids: np.ndarray, times_s: np.ndarray, hits: np.ndarray) -> dict[str, Any]:
    rows, p_hit, memory = miss_memory(ids, times_s, hits)
    return {"memory_rows": rows, "p_hit": p_hit, "memory_s": memory}


def _table(name: str, edges: np.ndarray, prof: dict[str, Any]) -> list[str]:
    lines = [f"### {name}", "", "| range bin [m] | looks | Pd | lone detections (scans) | "
             "Pf | looks at clutter | Pc |", "|---|---|---|---|---|---|---|"]
    for i in range(edges.size - 1):
        lines.append(f"| {edges[i]:g}–{edges[i + 1]:g} | {prof['looks'][i]} | "
                     f"{prof['pd'][i]:.3f} | {prof['false'][i]} ({prof['scans'][i]}) | "
                     f"{prof['pf'][i]:.4f} | {prof['clutter_looks'][i]} | "
                     f"{prof['pc'][i]:.3f} |")
    lines.append("")
    lines.append("```yaml")
    lines.append(f"range_edges_m: [{', '.join(f'{e:g}' for e in edges)}]")
    lines.append("detection_probability: [" + ", ".join(f"{v:.3f}" for v in prof["pd"]) + "]")
    lines.append("false_probability: [" + ", ".join(f"{v:.4f}" for v in prof["pf"]) + "]")
    lines.append("clutter_probability: [" + ", ".join(f"{v:.3f}" for v in prof["pc"]) + "]")
    lines.append("```")
    lines.append("")
    lines.append(f"Miss memory: pairs of looks at a landmark (P(hit) {prof['p_hit']:.3f} "
                 "over all looks):")
    lines.append("")
    lines.append("| gap [s] | pairs | P(hit \\| hit before) | P(hit \\| miss before) |")
    lines.append("|---|---|---|---|")
    for lo, hi, n, ph, pm in prof["memory_rows"]:
        if n:
            lines.append(f"| {lo:g}–{hi:g} | {n} | {ph:.3f} | {pm:.3f} |")
    lines.append("")
    lines.append(f"A miss stops predicting the next look from a gap of {prof['memory_s']:g} s: "
                 f"`consistency.look_interval_s: {max(prof['memory_s'], 0.2):g}` (at least "
                 "the 0.2 s of the existence evidence's look).")
    lines.append("")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    from agv_slam.offline import load_configs
    from bringup import closed_loop as cl

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3, help="closed-loop runs per sim profile")
    ap.add_argument("--sources", default="default,hard,mrclam")
    ap.add_argument("--report", type=Path, default=None)
    args = ap.parse_args(argv)
    lines = [__doc__.split("\n\n", 2)[1].strip(), ""]
    for src in args.sources.split(","):
        if src == "mrclam":
            cfg = load_configs(str(ROOT / "agv_slam" / "config" / "mrclam.yaml"))[0]
            edges = np.asarray(cfg.landmarks.range_edges_m, dtype=float)
            prof = _mrclam_profile(edges, cfg.landmarks.half_fov_rad, cfg.landmarks.occlusion_radius_m,
                                   cfg.landmarks.tentative_radius_m)
            name = "MRCLAM Dataset 1, agv_slam/config/mrclam.yaml (camera, 5 robots)"
        else:
            setup = cl.load_setup(profile=src)
            edges = np.asarray(setup.slam.landmarks.range_edges_m, dtype=float)
            prof = _sim_profile(src, args.seeds, edges)
            name = f"simulator, profile `{src}` ({args.seeds} closed-loop laps)"
        print("\n".join(_table(name, edges, prof)))
        lines += _table(name, edges, prof)
    if args.report:
        from bench.results_page import write_page

        write_page(args.report, "Detection profile of the landmark evidence model",
                   "make detection-profile", "\n".join(lines))
        print(f"wrote {args.report}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
