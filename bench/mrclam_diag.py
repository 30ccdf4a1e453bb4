"""Diagnosis of the unknown-association SLAM on MRCLAM Dataset 1 with the barcodes.

    python bench/mrclam_diag.py [--robots 2 4] [--params-file agv_slam/config/mrclam.yaml]
        [--oracle none|no-robots|known] [--events N] [--set key=value ...]

Runs ``slam_offline``'s replay of one robot's bag with the SLAM instrumented (class-level
wrappers on EkfSlam; the barcodes never reach the filter's decisions) and labels every
measurement with its subject from ``RobotK_Measurement.dat`` + ``Barcodes.dat``: each map
landmark gets the subject of the detection that created it, each association is then
right (same subject), wrong (another landmark), or a robot matched to a landmark. Prints
per robot the decision counts, the map landmarks born from robots and the first wrong
associations with the pose error (SE(2)-aligned as the ATE) at that time.
``--oracle no-robots`` drops the other robots' measurements before the SLAM, ``known``
associates by barcode (landmarks initialized at their first sighting): what bounds the
result, never part of the stack. Prints figures; writes only the bags under OUT.
"""

from __future__ import annotations

import os

for _k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
from collections import Counter  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from dataclasses import dataclass, field, replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

if not __package__:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import eval_real  # noqa: E402
from bringup import metrics as mt  # noqa: E402

ROBOT_SUBJECTS = range(1, 6)


def subjects_per_frame(dataset: Path, robot: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """Stamps [ns] of the detection sets and the subject of each of their rows."""
    from agv_slam.mrclam import dataset_file, detection_sets, read_table

    meas = read_table(dataset_file(dataset, f"Robot{robot}_Measurement.dat"), 4)
    bc = read_table(dataset_file(dataset, "Barcodes.dat"), 2)
    subj_of = {int(b): int(s) for s, b in bc}
    subj = np.array([subj_of.get(int(b), -1) for b in meas[:, 1]])
    sets = detection_sets(meas[:, 0], meas[:, 2], meas[:, 3])
    out, a = [], 0
    for d in sets:
        k = d.points.shape[0]
        out.append(subj[a:a + k])
        a += k
    return np.array([d.stamp_ns for d in sets], dtype=np.int64), out


@dataclass
class Trace:
    stamps_ns: np.ndarray
    subjects: list[np.ndarray]
    oracle: str = "none"
    uid_next: int = 0
    counts: Counter = field(default_factory=Counter)
    events: list[tuple] = field(default_factory=list)  # (t, kind, subject, label, d2)
    births: list[tuple] = field(default_factory=list)  # (t, uid, subject)
    deaths: dict[int, float] = field(default_factory=dict)
    label: dict[int, int] = field(default_factory=dict)
    updates: Counter = field(default_factory=Counter)
    poses: list[tuple] = field(default_factory=list)  # (t, x, y, th, tr P_xy, P_thth)
    cur_subj: np.ndarray | None = None
    cur_z: np.ndarray | None = None
    cur_t: float = 0.0
    known: dict[int, int] = field(default_factory=dict)  # subject -> uid (oracle known)
    frames: list[tuple] = field(default_factory=list)  # (t, [(subject, decision)])


TRACE: Trace | None = None


def instrument() -> None:
    """Wrap EkfSlam's observe / association / add / marginalize to fill TRACE."""
    from agv_slam import ekf as ekf_mod
    from agv_slam.association import Association

    E = ekf_mod.EkfSlam
    orig_observe, orig_assoc = E.observe, E.associate_with_predictions
    orig_add, orig_marg = E.add_landmark, E.marginalize_landmarks

    def uids(self: object) -> list[int]:
        if not hasattr(self, "_diag_uids"):
            self._diag_uids = []  # type: ignore[attr-defined]
        return self._diag_uids  # type: ignore[attr-defined,no-any-return]

    def observe(self, z, stamp_s, allow_new=True):  # type: ignore[no-untyped-def]
        tr = TRACE
        assert tr is not None
        t_ns = stamp_s * 1e9
        k = int(np.argmin(np.abs(tr.stamps_ns - t_ns)))
        subj = tr.subjects[k]
        zz = np.asarray(z, dtype=float).reshape(-1, 2)
        if zz.shape[0] != subj.size:
            subj = np.full(zz.shape[0], -1)
        if tr.oracle in ("no-robots", "known"):
            keep = ~np.isin(subj, ROBOT_SUBJECTS)
            zz, subj = zz[keep], subj[keep]
        tr.cur_subj, tr.cur_z, tr.cur_t = subj, zz, stamp_s
        P = self.state.Pbuf
        tr.poses.append((stamp_s, *self.state.xbuf[:3].tolist(), float(P[0, 0] + P[1, 1]),
                         float(P[2, 2])))
        return orig_observe(self, zz, stamp_s, allow_new)

    def associate(self, z):  # type: ignore[no-untyped-def]
        tr = TRACE
        assert tr is not None
        assoc, zhat, system = orig_assoc(self, z)
        subj = tr.cur_subj if tr.cur_subj is not None and tr.cur_subj.size == z.shape[0] \
            else np.full(z.shape[0], -1)
        ids = uids(self)
        if tr.oracle == "known":
            inv = {u: j for j, u in enumerate(ids)}
            matches, new = [], []
            for i, s in enumerate(subj.tolist()):
                u = tr.known.get(s)
                if u is not None and u in inv:
                    matches.append((i, inv[u]))
                else:
                    new.append(i)
            assoc = Association(tuple(matches), tuple(new), (), (), "nn")
            if matches:
                system = self.pair_system(z, np.array(matches, dtype=np.intp), zhat,
                                          *self.predicted_observations()[1:])
            else:
                system = None
        dec: dict[int, str] = {}
        for i, j in assoc.matches:
            dec[i] = f"->{tr.label.get(ids[j], -1)}"
        for name in ("new", "ambiguous", "rejected"):
            for i in getattr(assoc, name):
                dec[i] = name[:3]
        tr.frames.append((tr.cur_t, [(int(subj[i]), dec.get(i, "?"))
                                     for i in range(z.shape[0])]))
        for i, j in assoc.matches:
            s, u = int(subj[i]), ids[j]
            lab = tr.label.get(u, -1)
            kind = ("robot_matched" if s in ROBOT_SUBJECTS else
                    "right" if lab == s else "wrong")
            tr.counts[kind] += 1
            tr.updates[u] += 1
            if kind != "right":
                tr.events.append((tr.cur_t, kind, s, lab, u))
        for name in ("new", "ambiguous", "rejected"):
            for i in getattr(assoc, name):
                s = int(subj[i])
                tr.counts[f"{name}_{'robot' if s in ROBOT_SUBJECTS else 'landmark'}"] += 1
                if name == "new" and s not in ROBOT_SUBJECTS:
                    u = tr.known.get(s)
                    if u is not None and u in set(ids):
                        tr.counts["new_but_mapped"] += 1
        return assoc, zhat, system

    def add_landmark(self, z, log_odds=None):  # type: ignore[no-untyped-def]
        tr = TRACE
        assert tr is not None
        j = orig_add(self, z, log_odds)
        s = -1
        if tr.cur_z is not None:
            dz = np.abs(tr.cur_z - np.asarray(z).reshape(1, 2)).sum(axis=1)
            if dz.size and dz.min() < 1e-9:
                s = int(tr.cur_subj[int(np.argmin(dz))])
        u = tr.uid_next
        tr.uid_next += 1
        uids(self).append(u)
        tr.label[u] = s
        tr.births.append((tr.cur_t, u, s))
        if s not in ROBOT_SUBJECTS:
            if s in tr.known:
                tr.counts["duplicate_landmarks"] += 1  # its subject still has one
            else:
                tr.known[s] = u
        return j

    def marginalize(self, indices):  # type: ignore[no-untyped-def]
        tr = TRACE
        assert tr is not None
        drop = sorted({int(j) for j in indices})
        ids = uids(self)
        for j in drop:
            tr.deaths[ids[j]] = tr.cur_t
            s = tr.label.get(ids[j])
            if s is not None and tr.known.get(s) == ids[j]:
                del tr.known[s]
        orig_marg(self, indices)
        self._diag_uids = [u for k, u in enumerate(ids) if k not in set(drop)]

    E.observe, E.associate_with_predictions = observe, associate
    E.add_landmark, E.marginalize_landmarks = add_landmark, marginalize


def known_config(cfg):  # type: ignore[no-untyped-def]
    """Known association: one sighting makes a landmark, nothing deleted or merged."""
    return replace(cfg, landmarks=replace(cfg.landmarks.without_evidence(),
                                          tentative_min_span_s=0.0, tentative_max_speed_m_s=0.0,
                                          min_separation_m=0.0))


def run(robot: int, dataset: Path, params: Path, out: Path, oracle: str, n_events: int,
        overrides: dict[str, str], timeline: list[float] | None = None
        ) -> dict[str, float]:
    global TRACE
    from agv_msgs_py.conventions import TOPIC_GROUND_TRUTH, TOPIC_SLAM_LANDMARKS, TOPIC_SLAM_ODOM
    from agv_slam.mrclam_convert import TOPIC_LANDMARKS_TRUTH, bag_config, convert
    from agv_slam.offline import load_configs, replay

    out.mkdir(parents=True, exist_ok=True)
    bag, slam_bag = out / f"robot{robot}.mcap", out / f"robot{robot}_slam.mcap"
    convert(dataset, robot, bag, bag_config(params))
    slam_cfg, det_cfg = load_configs(str(params))
    robot_o = {k[6:]: float(v) for k, v in overrides.items() if k.startswith("robot.")}
    top = {k: v for k, v in overrides.items() if not k.startswith("robot.")}
    if top:
        typed = {k: type(getattr(slam_cfg, k))(v) if not isinstance(getattr(slam_cfg, k), bool)
                 else v.lower() in ("1", "true") for k, v in top.items()}
        slam_cfg = replace(slam_cfg, **typed)
    if robot_o:  # the SLAM's geometry only (the bag keeps the params file's)
        slam_cfg = replace(slam_cfg, robot=replace(slam_cfg.robot, **robot_o))
    if oracle == "known":
        slam_cfg = known_config(slam_cfg)
    stamps, subj = subjects_per_frame(dataset, robot)
    TRACE = Trace(stamps, subj, oracle)
    replay(str(bag), str(slam_bag), slam_cfg, det_cfg, landmarks="bag")
    tr = TRACE
    t_gt, gt = eval_real.read_odometry(bag, TOPIC_GROUND_TRUTH)
    true_lm = eval_real.read_last_points(bag, TOPIC_LANDMARKS_TRUTH)
    t_est, est = eval_real.read_odometry(slam_bag, TOPIC_SLAM_ODOM)
    slam_map = eval_real.read_last_points(slam_bag, TOPIC_SLAM_LANDMARKS)
    ate = mt.aligned_trajectory_error(t_est, est, t_gt, gt)
    lm = mt.nearest_landmark_errors(ate.alignment.apply(slam_map), true_lm,
                                    eval_real.SPURIOUS_GATE_M)
    t0 = t_gt[0]
    pose = np.array(tr.poses)
    # the map frame is the robot's start pose: the truth moved into it (not the ATE's fit)
    c0, s0 = np.cos(gt[0, 2]), np.sin(gt[0, 2])
    gx0 = np.interp(pose[:, 0], t_gt, gt[:, 0]) - gt[0, 0]
    gy0 = np.interp(pose[:, 0], t_gt, gt[:, 1]) - gt[0, 1]
    gx, gy = c0 * gx0 + s0 * gy0, -s0 * gx0 + c0 * gy0
    gth = np.interp(pose[:, 0], t_gt, np.unwrap(gt[:, 2])) - gt[0, 2]
    err = np.hypot(pose[:, 1] - gx, pose[:, 2] - gy)
    eth = np.remainder(pose[:, 3] - gth + np.pi, 2 * np.pi) - np.pi

    def at(t: float) -> str:
        k = int(np.clip(np.searchsorted(pose[:, 0], t), 0, len(pose) - 1))
        return (f"pos err {err[k]:.2f} m, yaw err {eth[k]:+.2f} rad, "
                f"sd_xy {np.sqrt(pose[k, 4]):.2f} m, sd_yaw {np.sqrt(pose[k, 5]):.3f}")

    print(f"\n=== robot {robot}  oracle={oracle}  ATE {ate.ate_m:.3f} m  map {slam_map.shape[0]}"
          f"  lm RMSE {lm.rmse_m:.3f}  spurious {lm.spurious}")
    c = tr.counts
    print("  decisions: " + ", ".join(f"{k} {v}" for k, v in sorted(c.items())))
    robot_born = [(t, u, s) for t, u, s in tr.births if s in ROBOT_SUBJECTS]
    print(f"  landmarks created {len(tr.births)}, from robots {len(robot_born)}, "
          f"while their landmark's first one was still mapped {c['duplicate_landmarks']}")
    for t, u, s in robot_born[:n_events]:
        d = tr.deaths.get(u)
        print(f"    t={t - t0:7.1f} s uid {u} from robot {s}: {tr.updates[u]} updates, "
              f"{'deleted at ' + format(d - t0, '.1f') + ' s' if d else 'kept'}; {at(t)}")
    print(f"  first wrong/robot associations (of {len(tr.events)}):")
    for t, kind, s, lab, u in tr.events[:n_events]:
        print(f"    t={t - t0:7.1f} s {kind:13s} subject {s:2d} -> landmark of {lab:2d} (uid {u});"
              f" {at(t)}")
    if timeline is not None:
        for t, ds in tr.frames:
            if timeline[0] <= t - t0 <= timeline[1]:
                print(f"    {t - t0:7.1f} " + " ".join(f"{a}{b}" for a, b in ds)
                      + f"   | {at(t)}")
    # error over time: when does it go bad
    for q in (0.25, 0.5, 1.0):
        bad = np.flatnonzero(err > q)
        print(f"  pos err first > {q} m at "
              f"{(pose[bad[0], 0] - t0) if bad.size else float('nan'):.1f} s")
    return {"ate": ate.ate_m, "map": slam_map.shape[0], "rmse": lm.rmse_m,
            "spurious": lm.spurious}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[2, 4])
    ap.add_argument("--params-file", type=Path, default=eval_real.DEFAULT_PARAMS)
    ap.add_argument("--dataset", type=Path, default=eval_real.DEFAULT_DATASET)
    ap.add_argument("--out", type=Path, default=Path("/tmp/mrclam_diag"))
    ap.add_argument("--oracle", choices=("none", "no-robots", "known"), default="none")
    ap.add_argument("--events", type=int, default=12)
    ap.add_argument("--timeline", type=float, nargs=2, default=None)
    ap.add_argument("--set", nargs="*", default=[], help="SlamConfig overrides key=value")
    args = ap.parse_args(argv)
    instrument()
    overrides = dict(s.split("=", 1) for s in args.set)
    res = [run(k, args.dataset, args.params_file, args.out, args.oracle, args.events, overrides,
               args.timeline)
           for k in args.robots]
    print("\nATE " + " ".join(f"{r['ate']:.3f}" for r in res)
          + f"  median {np.median([r['ate'] for r in res]):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
