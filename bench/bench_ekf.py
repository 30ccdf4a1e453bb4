"""EKF-SLAM benchmark: one scan update (prediction + 10 observations) vs landmark count n.

Design notes: ``docs/design.md`` (bench_ekf.py).
"""

from __future__ import annotations

import copy
import json
import math
import os
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass, replace

import numpy as np

from agv_msgs_py.diff_drive import arc_displacement, wheel_increments_to_motion
from agv_msgs_py.geometry import wrap_angles
from bench.bench_common import REPO_ROOT, Row, SectionResult, fmt_bytes, fmt_us
from tests.support.dense_ekf import DenseEkfSlam

SIZES = (10, 50, 100, 200, 500, 1000, 2000)
N_OBS = 10
DENSITY_M2_PER_ROD = 6.0
#: Per scan, predict + observe(10) with association over all n [us], by n.
TARGET_SCAN_US = {100: 300.0, 1000: 5000.0, 2000: 15000.0}
TARGET_RATIO_N200 = 10.0
#: Active area of the compressed EKF rows: reach 9 m (detections to 8 m + margin), a switch
#: 3 m from the area's centre, A = landmarks within 12 m.
CEKF_REACH_M, CEKF_SWITCH_M, CEKF_RADIUS_M = 9.0, 3.0, 12.0
#: The scenario drives 0.5 m/s at 25 scans/s: a switch every 3 m is one every 150 scans.
CEKF_SCANS_PER_SWITCH = round(CEKF_SWITCH_M / (0.5 / 25.0))
#: Scans of the long compressed-EKF run (n in TARGET_SCAN_US): two switch intervals.
CEKF_LONG_SCANS = 2 * CEKF_SCANS_PER_SWITCH + 20
#: Above this n the dense baseline is skipped (~10 s a scan at n = 1000, 8x that at 2000).
DENSE_MAX_N = 1000


@dataclass
class Scan:
    """Inputs of one scan update."""

    d_phi_r: float
    d_phi_l: float
    ids: np.ndarray  # landmark indices observed
    z: np.ndarray  # (m, 2) range [m], bearing [rad]


def _observe_true(pose: np.ndarray, lm: np.ndarray, mount: tuple[float, float, float]
                  ) -> np.ndarray:
    """(k, 2) exact range-bearing of map points ``lm`` from the laser at robot ``pose``."""
    x, y, th = pose
    mx, my, myaw = mount
    sx = x + math.cos(th) * mx - math.sin(th) * my
    sy = y + math.sin(th) * mx + math.cos(th) * my
    d = lm - np.array([sx, sy])
    b = np.arctan2(d[:, 1], d[:, 0]) - th - myaw
    return np.column_stack([np.hypot(d[:, 0], d[:, 1]), wrap_angles(b)])


def _move(pose: np.ndarray, d_r: float, d_l: float, r: float, s: float) -> np.ndarray:
    ds, dth = wheel_increments_to_motion(d_r, d_l, r, s)
    return pose + np.array([*arc_displacement(float(pose[2]), ds, dth), dth])


def build_scenario(n: int, n_scans: int, seed: int = 0, n_obs: int = N_OBS
                   ) -> tuple[object, list[Scan]]:
    """A populated :class:`agv_slam.ekf.EkfSlam` with n landmarks and the scans to apply."""
    from agv_slam.ekf import EkfSlam
    from agv_slam.landmark_evidence import LandmarksConfig
    from tests.support.evaluation import slam_config

    rng = np.random.default_rng(seed + n)
    cfg = slam_config(landmarks__max_count=max(n, 1), landmarks__initial_capacity=min(32, max(n, 1)),
                     landmarks=LandmarksConfig().without_evidence())
    ekf = EkfSlam(cfg)
    mount = (cfg.robot.laser_mount_x_m, cfg.robot.laser_mount_y_m, cfg.robot.laser_mount_yaw_rad)
    sr, sb = cfg.noise.range_sigma_m, cfg.noise.bearing_sigma_rad
    radius = max(math.sqrt(n * DENSITY_M2_PER_ROD / math.pi), 4.0)
    # rods at constant density, at least 1 m from the laser, at least 0.8 m apart
    pts: list[np.ndarray] = []
    while len(pts) < n:
        cand = rng.uniform(-radius, radius, size=(4 * n, 2))
        cand = cand[(np.hypot(*cand.T) <= radius) & (np.hypot(cand[:, 0] - 0.45, cand[:, 1]) > 1.0)]
        for p in cand:
            if len(pts) == n:
                break
            if not pts or np.min(np.hypot(*(np.asarray(pts) - p).T)) > 0.8:
                pts.append(p)
    truth = np.asarray(pts).reshape(-1, 2)
    pose = ekf.pose()
    z0 = _observe_true(pose, truth, mount)
    for k in range(n):
        ekf.add_landmark(z0[k] + rng.normal(0.0, [sr, sb]))
    r_w, s_half = cfg.robot.wheel_radius_m, cfg.robot.half_separation_m

    def make_scan(pose: np.ndarray, t: int) -> tuple[np.ndarray, Scan]:
        v, w = 0.5, 0.3 * math.sin(0.05 * t)  # [m/s], [rad/s]
        dt = 1.0 / 25.0
        d_r = (v + w * s_half) * dt / r_w
        d_l = (v - w * s_half) * dt / r_w
        pose = _move(pose, d_r, d_l, r_w, s_half)
        z_all = _observe_true(pose, truth, mount)
        near = np.flatnonzero(z_all[:, 0] < 8.0)
        pool = near if near.size >= n_obs else np.argsort(z_all[:, 0])[:max(n_obs, 1)]
        ids = np.sort(rng.choice(pool, size=min(n_obs, pool.size), replace=False))
        z = z_all[ids] + rng.normal(0.0, [sr, sb], size=(ids.size, 2))
        noise = rng.normal(0.0, 0.002, size=2)  # odometry error on the increments [rad]
        return pose, Scan(d_r + noise[0], d_l + noise[1], ids, z)

    # warm the state up: P becomes the full correlated covariance of a running filter
    for t in range(5):
        pose, sc = make_scan(pose, t)
        apply_core(ekf, sc)
    scans = []
    for t in range(5, 5 + n_scans):
        pose, sc = make_scan(pose, t)
        scans.append(sc)
    return ekf, scans


def apply_core(ekf: object, sc: Scan) -> None:
    """Prediction + sequential updates with the core (known association)."""
    ekf.predict(sc.d_phi_r, sc.d_phi_l)  # type: ignore[attr-defined]
    for j, z in zip(sc.ids.tolist(), sc.z, strict=True):
        ekf.update(j, z)  # type: ignore[attr-defined]


def apply_batch(ekf: object, sc: Scan) -> None:
    """Prediction + one batched update of the scan's observations (known association)."""
    ekf.predict(sc.d_phi_r, sc.d_phi_l)  # type: ignore[attr-defined]
    ekf.update_batch(sc.ids, sc.z)  # type: ignore[attr-defined]


def sequential_reference(ekf: object) -> object:
    """A copy of ``ekf`` configured as the sequential reference (NN, one update at a time)."""
    ref = copy.deepcopy(ekf)
    cfg = ref.config  # type: ignore[attr-defined]
    ref.set_config(replace(cfg, association=replace(cfg.association, method="nn"),  # type: ignore[attr-defined]
                           batch_update=False))
    return ref


def batch_vs_sequential(batch: object, seq: object) -> float:
    """Largest |x_batch − x_seq| in units of the batch's posterior standard deviations."""
    sd = np.sqrt(np.diag(batch.P))  # type: ignore[attr-defined]
    dx = np.abs(batch.x - seq.x)  # type: ignore[attr-defined]
    dx[2] = abs(math.remainder(float(batch.x[2] - seq.x[2]), 2 * math.pi))  # type: ignore[attr-defined]
    return float(np.max(dx / sd))


def apply_dense(d: DenseEkfSlam, sc: Scan) -> None:
    d.predict(sc.d_phi_r, sc.d_phi_l)
    for j, z in zip(sc.ids.tolist(), sc.z, strict=True):
        d.update(j, z)


def apply_observe(ekf: object, sc: Scan, stamp_s: float) -> object:
    """Prediction + the core's full ``observe`` (association over all landmarks)."""
    ekf.predict(sc.d_phi_r, sc.d_phi_l)  # type: ignore[attr-defined]
    return ekf.observe(sc.z, stamp_s)  # type: ignore[attr-defined]


def compare(ekf: object, dense: DenseEkfSlam) -> dict[str, float | bool]:
    """Largest differences between the core's and the baseline's (x, P)."""
    x, P = ekf.x, ekf.P  # type: ignore[attr-defined]
    dx = np.abs(x - dense.x)
    dx[2] = abs((x[2] - dense.x[2] + math.pi) % (2 * math.pi) - math.pi)
    dP = np.abs(P - dense.P)
    ok = bool(np.all(dx <= 1e-9 + 1e-7 * np.abs(x))
              and np.allclose(P, dense.P, rtol=1e-6, atol=1e-9 * float(np.max(np.abs(P)))))
    return {"allclose": ok, "max_abs_dx": float(dx.max()), "max_abs_dP": float(dP.max()),
            "max_abs_P": float(np.max(np.abs(P)))}


def bench_cekf(ekf0: object, scans: list[Scan], n_core: int, obs: object, long: bool
               ) -> dict[str, float | int]:
    """The compressed EKF from the same start state as ``obs`` (plain ``observe`` on
    ``scans[:1 + n_core]``): per scan in an area (association over A only; the median, a
    switch in those scans is an outlier) and its difference to ``obs`` after a global
    update; with ``long`` a run over all ``scans`` (several switches; after a warm-up scan
    and switch) against the plain filter on the same scans: mean CPU per scan
    (amortized), the scans with a switch, one global update, the difference."""
    from agv_slam.cekf import AreaConfig, CompressedEkf

    area = AreaConfig(CEKF_REACH_M, CEKF_SWITCH_M, CEKF_RADIUS_M)
    c = CompressedEkf.from_filter(ekf0, area)  # type: ignore[arg-type]
    apply_observe(c, scans[0], 0.0)
    t_scan = _timed(lambda k: apply_observe(c, scans[k], 0.04 * k), range(1, 1 + n_core))
    cpu_scan = np.asarray(CPU_NS)
    out: dict[str, float | int] = {
        "cekf_scan_median_us": float(np.median(t_scan)) * 1e-3,
        "cekf_scan_cpu_median_us": float(np.median(cpu_scan)) * 1e-3,
        "cekf_scan_p99_us": float(np.percentile(t_scan, 99)) * 1e-3,
        "cekf_active_landmarks": c.active.n_landmarks,
        "cekf_switches_while_timed": c.switches,
    }
    out["cekf_vs_plain_max_abs_dx"], out["cekf_vs_plain_max_abs_dP"] = _cekf_diff(c, obs)
    if not long:
        return out
    c = CompressedEkf.from_filter(ekf0, area)  # type: ignore[arg-type]
    plain = copy.deepcopy(ekf0)
    apply_observe(c, scans[0], 0.0)  # warm-up, both: a scan (and a switch: the first
    c.switch()  # global update touches its buffers' pages for the first time)
    apply_observe(plain, scans[0], 0.0)
    switched: list[bool] = []

    def step(k: int) -> None:
        s0 = c.switches
        apply_observe(c, scans[k], 0.04 * k)
        switched.append(c.switches > s0)

    t_long = _timed(step, range(1, len(scans)))
    cpu_long = np.asarray(CPU_NS)
    for k in range(1, len(scans)):
        apply_observe(plain, scans[k], 0.04 * k)
    sw = np.asarray(switched)
    t_gu = _timed(lambda _: c.global_update(), [0])
    out.update({
        "cekf_long_scans": int(sw.size), "cekf_long_switches": int(sw.sum()),
        "cekf_long_cpu_mean_us": float(np.mean(cpu_long)) * 1e-3,
        "cekf_long_wall_mean_us": float(np.mean(t_long)) * 1e-3,
        "cekf_long_no_switch_cpu_median_us": float(np.median(cpu_long[~sw])) * 1e-3,
        "cekf_long_switch_scan_cpu_median_us": (float(np.median(cpu_long[sw])) * 1e-3
                                                if sw.any() else math.nan),
        "cekf_global_update_median_us": float(t_gu[0]) * 1e-3,
        "cekf_global_update_cpu_median_us": CPU_NS[0] * 1e-3,
    })
    out["cekf_long_vs_plain_max_abs_dx"], out["cekf_long_vs_plain_max_abs_dP"] = _cekf_diff(
        c, plain)
    return out


def bench_paths(ekf0: object, scans: list[Scan], n_core: int) -> dict[str, float]:
    """Per scan CPU medians of predict + observe, plain and compressed (area as in
    :func:`bench_cekf`), on the scans of :func:`bench_size`'s observe rows from the same
    start state, three ways interleaved scan by scan (the machine's load shifts within a
    run; the three filters' buffers share the caches, so the figures run above the
    dedicated rows'): the compiled kernels (the default), the numpy kernels (``AGV_EKF_IMPL=pure``) and
    the code before the compiled kernels (issue 25: tests/support/ekf_reference.py)."""
    from agv_slam.cekf import AreaConfig, CompressedEkf
    from tests.support.ekf_reference import implementation, reference

    area = AreaConfig(CEKF_REACH_M, CEKF_SWITCH_M, CEKF_RADIUS_M)
    makers = {"observe": lambda: copy.deepcopy(ekf0),
              "cekf_scan": lambda: CompressedEkf.from_filter(ekf0, area)}  # type: ignore[arg-type]
    contexts = {"compiled": lambda: implementation("compiled"),
                "pure": lambda: implementation("pure"), "reference": reference}
    cpu = time.thread_time_ns
    out: dict[str, float] = {}
    for what, make in makers.items():  # the plain filters, then the compressed ones
        runs: list[tuple[str, Callable[[], AbstractContextManager[None]], object,
                         list[int]]] = []
        for label, context in contexts.items():
            with context():
                est = make()
                apply_observe(est, scans[0], 0.0)
            runs.append((f"{what}_{label}", context, est, []))
        for k in range(1, 1 + n_core):
            for _name, context, est, times in runs:
                with context():
                    c0 = cpu()
                    apply_observe(est, scans[k], 0.04 * k)
                    times.append(cpu() - c0)
        out.update({f"{name}_cpu_median_us": float(np.median(times)) * 1e-3
                    for name, _c, _e, times in runs})
    return out


def _cekf_diff(c: object, plain: object) -> tuple[float, float]:
    """Largest |x − x_plain| (heading wrapped) and |P − P_plain| (inf: maps differ in size);
    reading ``c.x`` makes a global update."""
    x, P = c.x, c.P  # type: ignore[attr-defined]
    ox, oP = plain.x, plain.P  # type: ignore[attr-defined]
    if x.shape != ox.shape:
        return math.inf, math.inf
    dx = np.abs(x - ox)
    dx[2] = abs(math.remainder(float(x[2] - ox[2]), 2 * math.pi))
    return float(dx.max()), float(np.max(np.abs(P - oP)))


CPU_NS: list[int] = []  # thread CPU time of the last _timed() calls [ns]


def _timed(fn, items):  # type: ignore[no-untyped-def]
    """Wall time [ns] per item; the thread CPU times go to CPU_NS."""
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    out = []
    CPU_NS.clear()
    for it in items:
        c0, t0 = cpu_clock(), clock()
        fn(it)
        out.append(clock() - t0)
        CPU_NS.append(cpu_clock() - c0)
    return np.asarray(out, dtype=np.int64)


def peak_temporaries(fn) -> int:  # type: ignore[no-untyped-def]
    """Peak bytes allocated (and not yet freed) while ``fn()`` runs (tracemalloc)."""
    tracemalloc.start()
    tracemalloc.reset_peak()
    base = tracemalloc.get_traced_memory()[0]
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return max(0, peak - base)


def bench_size(n: int, quick: bool) -> dict[str, object]:
    """Core vs dense at one landmark count (see docs/design.md)."""
    n_dense = {10: 40, 50: 30, 100: 20, 200: 10, 500: 3, 1000: 2}.get(n, 2)
    if n > DENSE_MAX_N:
        n_dense = 0
    n_core = 200 if n <= 200 else (60 if n <= 500 else 20)
    if quick:
        n_dense, n_core = min(n_dense, 3), min(n_core, 20)
    long = n in TARGET_SCAN_US and not quick
    ekf0, scans = build_scenario(n, max(n_core, n_dense, CEKF_LONG_SCANS if long else 0) + 1)
    dim = 3 + 2 * n
    # identical inputs: the same start state and the same scans for both
    core = copy.deepcopy(ekf0)
    dense = DenseEkfSlam(ekf0.x, ekf0.P, ekf0.config)  # type: ignore[attr-defined]
    apply_core(core, scans[0])  # warm-up scan, both
    if n_dense:
        apply_dense(dense, scans[0])
    # core first: a multithreaded BLAS left spinning by the dense products would slow it
    t_core_same = _timed(lambda sc: apply_core(core, sc), scans[1:1 + n_dense])
    cpu_core_same = np.asarray(CPU_NS)
    t_dense = _timed(lambda sc: apply_dense(dense, sc), scans[1:1 + n_dense])
    cpu_dense = np.asarray(CPU_NS)
    check = compare(core, dense) if n_dense else {"allclose": None}
    # more core scans for stable statistics (continuing from the same state)
    t_core_more = _timed(lambda sc: apply_core(core, sc), scans[1 + n_dense:1 + n_core])
    t_core = np.concatenate([t_core_same, t_core_more])
    cpu_core = np.concatenate([cpu_core_same, np.asarray(CPU_NS)])
    # the batched update on the same scans from the same start state
    batch = copy.deepcopy(ekf0)
    apply_batch(batch, scans[0])
    t_batch = _timed(lambda sc: apply_batch(batch, sc), scans[1:1 + n_core])
    cpu_batch = np.asarray(CPU_NS)
    seq_same = copy.deepcopy(ekf0)
    for sc in scans[:1 + n_core]:
        apply_core(seq_same, sc)
    batch_dev = batch_vs_sequential(batch, seq_same)
    # the full observe() path (association over all n) from the same start state:
    # default (JCBB + batched update), then the sequential reference (NN, one at a time)
    obs = copy.deepcopy(ekf0)
    apply_observe(obs, scans[0], 0.0)
    reports = []
    t_obs = _timed(lambda k: reports.append(apply_observe(obs, scans[k], 0.04 * k)),
                   range(1, 1 + n_core))
    cpu_obs = np.asarray(CPU_NS)
    matched = float(np.mean([len(r.updated) for r in reports]))  # type: ignore[attr-defined]
    obs_seq = sequential_reference(ekf0)
    apply_observe(obs_seq, scans[0], 0.0)
    t_obs_seq = _timed(lambda k: apply_observe(obs_seq, scans[k], 0.04 * k),
                       range(1, 1 + n_core))
    obs_dev = batch_vs_sequential(obs, obs_seq)
    cekf = bench_cekf(ekf0, scans, n_core, obs, long)
    paths = bench_paths(ekf0, scans, n_core)
    # memory: state proper, the core's allocated buffers, temporaries of one scan update
    state_bytes = 8 * (dim + dim * dim)
    alloc = sum(a.nbytes for a in (core.state.xbuf, core.state.Pbuf, core.state.scratch))  # type: ignore[attr-defined]
    tmp_core = peak_temporaries(lambda: apply_core(core, scans[-1]))
    tmp_dense = peak_temporaries(lambda: apply_dense(dense, scans[-1])) if n_dense else 0
    med_core = float(np.median(t_core)) * 1e-3
    med_dense = float(np.median(t_dense)) * 1e-3 if n_dense else math.nan
    med_same = float(np.median(t_core_same)) * 1e-3 if n_dense else math.nan
    cpu_same = float(np.median(cpu_core_same)) if n_dense else math.nan
    cpu_dense_med = float(np.median(cpu_dense)) if n_dense else math.nan
    return {
        "n": n, "dim": dim,
        "core_median_us": med_core, "core_p99_us": float(np.percentile(t_core, 99)) * 1e-3,
        "core_same_scans_median_us": med_same,
        "core_scans": int(t_core.size),
        "batch_median_us": float(np.median(t_batch)) * 1e-3,
        "batch_cpu_median_us": float(np.median(cpu_batch)) * 1e-3,
        "batch_vs_sequential_max_sigma": batch_dev,
        "observe_median_us": float(np.median(t_obs)) * 1e-3,
        "observe_p99_us": float(np.percentile(t_obs, 99)) * 1e-3,
        "observe_mean_matched": matched,
        "observe_sequential_median_us": float(np.median(t_obs_seq)) * 1e-3,
        "observe_vs_sequential_max_sigma": obs_dev,
        "dense_median_us": med_dense, "dense_scans": int(t_dense.size),
        "ratio_dense_over_core": med_dense / med_same,
        "core_cpu_median_us": float(np.median(cpu_core)) * 1e-3,
        "dense_cpu_median_us": cpu_dense_med * 1e-3,
        "ratio_cpu_dense_over_core": cpu_dense_med / cpu_same,
        "observe_cpu_median_us": float(np.median(cpu_obs)) * 1e-3,
        "state_bytes": state_bytes, "P_bytes": 8 * dim * dim, "core_allocated_bytes": alloc,
        "core_capacity": int(core.capacity),  # type: ignore[attr-defined]
        "core_temporaries_bytes": tmp_core, "dense_temporaries_bytes": tmp_dense,
        **cekf, **check, **paths,
    }


BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def blas_threads() -> str:
    """The BLAS thread limit this process runs with ("default" = all cores)."""
    return os.environ.get("OPENBLAS_NUM_THREADS", "default")


def bench_size_default_threads(n: int, quick: bool) -> dict[str, object]:
    """:func:`bench_size` in a child process with the BLAS thread limit removed."""
    env = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARS}
    cmd = [sys.executable, "-m", "bench.bench_ekf", "--size", str(n)]
    out = subprocess.run(cmd + (["--quick"] if quick else []), env=env, capture_output=True,
                         text=True, timeout=600, check=True, cwd=REPO_ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def scan_target(n: int, cpu_median_us: object) -> tuple[str, bool | None]:
    """The per-scan target of size ``n`` (if it has one) and whether a CPU median meets it."""
    if n not in TARGET_SCAN_US:
        return "", None
    return (f"<= {TARGET_SCAN_US[n] / 1000:g} ms",
            float(cpu_median_us) <= TARGET_SCAN_US[n])  # type: ignore[arg-type]


def run(quick: bool = False) -> SectionResult:
    t_start = time.perf_counter()
    res = SectionResult("ekf")
    sizes = (10, 100, 200) if quick else SIZES
    per_n = [bench_size(n, quick) for n in sizes]
    res.details["per_n"] = per_n
    res.details["observations_per_scan"] = N_OBS
    res.details["blas_threads"] = blas_threads()
    if blas_threads() != "default":
        res.details["n200_default_blas_threads"] = bench_size_default_threads(200, quick)
    for d in per_n:
        n = int(d["n"])  # type: ignore[call-overload]
        target, ok = scan_target(n, d["observe_cpu_median_us"])
        res.rows.append(Row(
            "ekf", f"n={n}: per scan, predict + observe({N_OBS}) incl. association, CPU / wall",
            f"{fmt_us(d['observe_cpu_median_us'])} / {fmt_us(d['observe_median_us'])}",  # type: ignore[arg-type]
            target, ok,
            f"medians of {d['core_scans']} scans (verdict on the thread CPU time: the "
            f"machine is shared); wall p99 {fmt_us(d['observe_p99_us'])}, "  # type: ignore[arg-type]
            f"{d['observe_mean_matched']:.1f} matched, P {fmt_bytes(d['P_bytes'])}"))  # type: ignore[arg-type]
    for d in per_n:
        n = int(d["n"])  # type: ignore[call-overload]
        target, ok = scan_target(n, d["cekf_scan_cpu_median_us"])
        res.rows.append(Row(
            "ekf", f"n={n}: compressed EKF per scan, predict + observe({N_OBS}) in an area "
            "(median), association over the active area only, CPU / wall",
            f"{fmt_us(d['cekf_scan_cpu_median_us'])} / {fmt_us(d['cekf_scan_median_us'])}",  # type: ignore[arg-type]
            target, ok,
            f"{d['cekf_active_landmarks']} landmarks in A (within {CEKF_RADIUS_M:g} m), "
            f"switches while timed: {d['cekf_switches_while_timed']}; vs plain observe on the "
            f"same scans after a global update: max |dx| {d['cekf_vs_plain_max_abs_dx']:.1e}, "
            f"max |dP| {d['cekf_vs_plain_max_abs_dP']:.1e}"))
        if "cekf_long_scans" not in d:
            continue
        res.rows.append(Row(
            "ekf", f"n={n}: compressed EKF amortized: mean per scan over {d['cekf_long_scans']} "
            f"scans with {d['cekf_long_switches']} switches (one per {CEKF_SWITCH_M:g} m: "
            f"{CEKF_SCANS_PER_SWITCH} scans at 0.5 m/s, 25 Hz), CPU / wall",
            f"{fmt_us(d['cekf_long_cpu_mean_us'])} / {fmt_us(d['cekf_long_wall_mean_us'])}",  # type: ignore[arg-type]
            target, float(d["cekf_long_cpu_mean_us"]) <= TARGET_SCAN_US[n],  # type: ignore[arg-type]
            f"CPU medians: scan without a switch {fmt_us(d['cekf_long_no_switch_cpu_median_us'])}, "  # type: ignore[arg-type]
            f"scan with one {fmt_us(d['cekf_long_switch_scan_cpu_median_us'])}; one global "  # type: ignore[arg-type]
            f"update {fmt_us(d['cekf_global_update_cpu_median_us'])} CPU; vs plain observe "  # type: ignore[arg-type]
            f"on the same scans: max |dx| {d['cekf_long_vs_plain_max_abs_dx']:.1e}, "
            f"max |dP| {d['cekf_long_vs_plain_max_abs_dP']:.1e}"))
    for d in per_n:
        res.rows.append(Row(
            "ekf", f"n={d['n']}: per scan CPU, compiled kernels | numpy kernels | before "
            "(issue 25); plain EKF, then compressed",
            " | ".join(fmt_us(d[f"observe_{p}_cpu_median_us"])  # type: ignore[arg-type]
                       for p in ("compiled", "pure", "reference")) + "; "
            + " | ".join(fmt_us(d[f"cekf_scan_{p}_cpu_median_us"])  # type: ignore[arg-type]
                         for p in ("compiled", "pure", "reference")),
            note=f"medians of {d['core_scans']} scans, the three interleaved scan by scan from "
            "the same start state; compiled: agv_slam/_ekf_c.c (the default), numpy: "
            "AGV_EKF_IMPL=pure, before: the code before the compiled kernels "
            "(tests/support/ekf_reference.py)"))
    for d in per_n:
        n = int(d["n"])  # type: ignore[call-overload]
        dense_txt = (fmt_us(d["dense_median_us"]) if d["dense_scans"]  # type: ignore[arg-type]
                     else f"skipped (n > {DENSE_MAX_N})")
        res.rows.append(Row(
            "ekf", f"n={n}: predict+{N_OBS} updates sequential core | dense",
            f"{fmt_us(d['core_median_us'])} | {dense_txt}",  # type: ignore[arg-type]
            note=(f"dense/core {d['ratio_dense_over_core']:.1f}x (CPU time "
                  f"{d['ratio_cpu_dense_over_core']:.1f}x), core CPU-time median "
                  f"{fmt_us(d['core_cpu_median_us'])}, allclose={d['allclose']}"  # type: ignore[arg-type]
                  if d["dense_scans"] else
                  f"core CPU-time median {fmt_us(d['core_cpu_median_us'])}; dense baseline "  # type: ignore[arg-type]
                  f"not run above n = {DENSE_MAX_N} (tens of seconds a scan)")))
    for d in per_n:
        res.rows.append(Row(
            "ekf", f"n={d['n']}: predict+{N_OBS} batched | observe() JCBB+batch | sequential NN",
            f"{fmt_us(d['batch_median_us'])} | {fmt_us(d['observe_median_us'])} | "  # type: ignore[arg-type]
            f"{fmt_us(d['observe_sequential_median_us'])}",  # type: ignore[arg-type]
            note=f"batched vs sequential after {d['core_scans']} scans: max |dx| "
            f"{d['batch_vs_sequential_max_sigma']:.3f} sigma (known association), "
            f"{d['observe_vs_sequential_max_sigma']:.3f} sigma (observe)"))
    for d in per_n:
        if d["n"] == 200:
            ratio = float(d["ratio_dense_over_core"])  # type: ignore[arg-type]
            res.rows.append(Row("ekf", "n=200: dense / core (same scans, same run)",
                                f"{ratio:.1f}x", f">= {TARGET_RATIO_N200:.0f}x",
                                ratio >= TARGET_RATIO_N200 and bool(d["allclose"]),
                                ("estimates allclose" if d["allclose"] else "ESTIMATES DIFFER")
                                + f", BLAS threads: {blas_threads()}"))
    mt = res.details.get("n200_default_blas_threads")
    if mt:
        ratio = float(mt["ratio_dense_over_core"])
        res.rows.append(Row("ekf", "n=200 with all-core BLAS: core | dense, ratio",
                            f"{fmt_us(mt['core_median_us'])} | {fmt_us(mt['dense_median_us'])}, "
                            f"{ratio:.1f}x", f">= {TARGET_RATIO_N200:.0f}x",
                            ratio >= TARGET_RATIO_N200 and bool(mt["allclose"]),
                            "child process without the thread limit"))
    for d in per_n:
        res.rows.append(Row(
            "ekf", f"n={d['n']}: memory P | core buffers | temporaries core/dense",
            f"{fmt_bytes(d['P_bytes'])} | {fmt_bytes(d['core_allocated_bytes'])} | "  # type: ignore[arg-type]
            f"{fmt_bytes(d['core_temporaries_bytes'])} / "  # type: ignore[arg-type]
            + (fmt_bytes(d["dense_temporaries_bytes"]) if d["dense_scans"] else "-"),  # type: ignore[arg-type]
            note=f"core capacity {d['core_capacity']} landmarks (x2 growth + scratch)"))
    res.wall_s = time.perf_counter() - t_start
    return res


if __name__ == "__main__":
    import sys

    from bench.bench_common import format_table

    if "--size" in sys.argv:  # one size, JSON out (used for the default-BLAS-threads run)
        n = int(sys.argv[sys.argv.index("--size") + 1])
        print(json.dumps(bench_size(n, quick="--quick" in sys.argv)))
        sys.exit(0)
    r = run(quick="--quick" in sys.argv)
    print(format_table(r.rows))
    for d in r.details["per_n"]:
        print({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in d.items()})
