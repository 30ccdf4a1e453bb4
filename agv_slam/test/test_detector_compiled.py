"""The detector's compiled path (``_detector_c``) against its numpy code: identical results.

Every field of the rods both give (centres, diameter bounds, beams, mean ranges, extents,
the hit beams, the diameter estimates and their sigmas) must be equal bit for bit, on
the simulator's scans of both built-in worlds and on random and hypothesis-made scans
with NaN, ±inf, zero, negative and out-of-range beams, rods at the scan edges and empty
scans; ``fit_circles`` and ``rod_diameters`` likewise on random groups of points.
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agv_hw_sim.lidar import LidarConfig, simulate_scan
from agv_hw_sim.world import builtin_world_path, load_world
from agv_msgs_py.robot_description import RobotDescription
from agv_slam import detector_base
from agv_slam.detector import Rods, detect_rods
from agv_slam.detector_base import DetectorConfig
from agv_slam.rod_fit import fit_circles, rod_diameters

METHODS = ("spike", "cluster")
LIDAR = LidarConfig()
A_MIN, A_INC = LIDAR.angle_min_rad, LIDAR.resolution_rad
_weird = [math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, 1e-30, 1e30, 30.0]


@pytest.fixture
def impl(monkeypatch: pytest.MonkeyPatch) -> Iterator[Callable[[str], None]]:
    """Sets ``detector_base.IMPLEMENTATION`` for the test (restored after it)."""
    def use(name: str) -> None:
        monkeypatch.setattr(detector_base, "IMPLEMENTATION", name)
    yield use


def _fields(rods: Rods) -> dict[str, Any]:
    r, b = rods.hits()
    return {"points": rods.points, "diameter_min_m": rods.diameter_min_m,
            "diameter_max_m": rods.diameter_max_m, "beams": rods.beams,
            "r_mean_m": rods.r_mean_m, "middle_extent_rad": rods.middle_extent_rad,
            "hit_ranges": r, "hit_bearings": b, "diameter_m": rods.diameter_m,
            "diameter_sigma_m": rods.diameter_sigma_m, "range_sigma_m": rods.range_sigma_m}


def _assert_identical(pure: dict[str, Any], compiled: dict[str, Any], what: str) -> None:
    for key, p in pure.items():
        c = compiled[key]
        if isinstance(p, float):
            assert p == c, f"{what}: {key} {p} != {c}"
            continue
        assert p.dtype == c.dtype and p.shape == c.shape, \
            f"{what}: {key} {p.dtype}{p.shape} != {c.dtype}{c.shape}"
        assert np.array_equal(p, c, equal_nan=True), f"{what}: {key}\n{p}\n{c}"


def _both(impl: Callable[[str], None], ranges: Any, cfg: DetectorConfig, a_min: float = A_MIN,
          a_inc: float = A_INC, **limits: float) -> tuple[dict[str, Any], dict[str, Any]]:
    """The rods' fields by the numpy code and by the compiled code (ScanError: both raise)."""
    out = []
    for name in ("pure", "compiled"):
        impl(name)
        out.append(_fields(detect_rods(ranges, a_min, a_inc, cfg, **limits)))
    return out[0], out[1]


def _configs() -> list[DetectorConfig]:
    base = DetectorConfig()
    cfgs = [dataclasses.replace(base, method=m) for m in METHODS]
    cfgs += [dataclasses.replace(base, method=m, max_skipped_beams=0) for m in METHODS]
    cfgs += [dataclasses.replace(base, method="cluster", cluster_line_tolerance_m=0.0,
                                 max_skipped_beams=3)]
    return cfgs


def _sim_scans(world_name: str, n: int, seed: int, lidar: LidarConfig = LIDAR
               ) -> list[np.ndarray]:
    """float32 scans (as the node gets them) of a built-in world at random poses in it."""
    world = load_world(builtin_world_path(world_name))
    mount = RobotDescription().laser_mount_pose
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = world.bounds()
    poses = np.column_stack([rng.uniform(x0 + 0.5, x1 - 0.5, n),
                             rng.uniform(y0 + 0.5, y1 - 0.5, n), rng.uniform(-math.pi, math.pi, n)])
    return [simulate_scan(world, p, lidar, rng, mount_pose=mount).astype(np.float32)
            for p in poses]


def test_the_compiled_path_is_the_default_and_runs_the_extension(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Without AGV_DETECTOR_IMPL the compiled code runs (its module is built), and each
    method calls it once per scan."""
    assert os.environ.get(detector_base.IMPLEMENTATION_ENV, "compiled") == detector_base.IMPLEMENTATION
    module = detector_base.compiled_detector()
    calls: list[str] = []
    for name in ("spike", "cluster", "rod_diameters"):
        real = getattr(module, name)
        monkeypatch.setattr(module, name, lambda *a, _f=real, _n=name: calls.append(_n) or _f(*a))
    monkeypatch.setattr(detector_base, "IMPLEMENTATION", "compiled")
    r = np.full(361, 6.0)
    r[100:104] = 2.0
    for m in METHODS:
        rods = detect_rods(r, A_MIN, A_INC, dataclasses.replace(DetectorConfig(), method=m))
        assert len(rods) == 1
        assert rods.diameter_min_m[0] <= rods.diameter_m[0] <= rods.diameter_max_m[0]
    assert calls == ["spike", "rod_diameters", "cluster", "rod_diameters"]


def test_the_environment_variable_selects_the_implementation() -> None:
    code = "import agv_slam.detector_base as d; print(d.IMPLEMENTATION)"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    for value in ("pure", "compiled"):
        env[detector_base.IMPLEMENTATION_ENV] = value
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                             text=True, timeout=60, check=True)
        assert out.stdout.strip() == value
    env[detector_base.IMPLEMENTATION_ENV] = "fast"
    bad = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode != 0 and "AGV_DETECTOR_IMPL='fast'" in bad.stderr


@pytest.mark.parametrize("world_name", ["default_world", "hard_world"])
def test_simulator_scans_give_identical_rods(impl: Callable[[str], None],
                                             world_name: str) -> None:
    """120 scans per world, every configuration, with and without the scan's limits."""
    found = 0
    for i, scan in enumerate(_sim_scans(world_name, 120, seed=11)):
        for cfg in _configs():
            for limits in ({}, {"scan_range_min": 0.05, "scan_range_max": LIDAR.max_range_m}):
                pure, compiled = _both(impl, scan, cfg, **limits)
                _assert_identical(pure, compiled, f"{world_name} scan {i} {cfg.method} {limits}")
                found += len(pure["points"])
    assert found > 1000  # the scenes have rods in view: this compared real detections


def test_noisy_scans_with_dropouts_and_invalid_beams_give_identical_rods(
        impl: Callable[[str], None]) -> None:
    """The simulator's dropouts (+inf) and invalid beams (NaN), then random NaN, ±inf, 0,
    negative and over-range values written over the beams."""
    lidar = dataclasses.replace(LIDAR, dropout_probability=0.03, nan_probability=0.03)
    rng = np.random.default_rng(5)
    found = 0
    for i, scan in enumerate(_sim_scans("default_world", 80, seed=3, lidar=lidar)):
        r = scan.astype(np.float64)
        pick = rng.random(r.size) < rng.uniform(0.0, 0.15)
        r[pick] = rng.choice(_weird, size=int(pick.sum()))
        for cfg in _configs():
            pure, compiled = _both(impl, r, cfg, scan_range_min=0.05,
                                   scan_range_max=float(rng.choice([8.0, 20.0, math.inf])))
            _assert_identical(pure, compiled, f"scan {i} {cfg.method}")
            found += len(pure["points"])
    assert found > 300


def _rod_ranges(n: int, inc: float, beams: list[int], r: float = 2.0, back: float = 6.0
                ) -> np.ndarray:
    """A background at ``back`` with 5 cm rods at range ``r`` around the given beams."""
    out = np.full(n, back)
    half = max(1, int(0.025 / (r * inc)))
    for b in beams:
        out[max(b - half, 0):b + half + 1] = r
    return out


@pytest.mark.parametrize("method", METHODS)
def test_edge_rods_empty_and_tiny_scans_are_identical(impl: Callable[[str], None],
                                                      method: str) -> None:
    cfg = dataclasses.replace(DetectorConfig(), method=method)
    n = 361
    cases: list[np.ndarray] = [np.zeros(0), np.full(n, np.nan), np.full(n, np.inf),
                               np.full(n, -np.inf), np.zeros(n), np.array([2.0]),
                               np.array([2.0, 6.0]), np.array([6.0, 2.0, 6.0])]
    for beams in ([0], [1], [n - 2], [n - 1], [0, n - 1], [2, 180, n - 3]):
        for back in (6.0, np.inf, np.nan):
            cases.append(_rod_ranges(n, A_INC, beams, back=back))
    alt = np.full(n, 6.0)
    alt[::2] = 2.0  # every other beam a spike
    cases += [alt, np.where(np.arange(n) % 3 == 0, np.nan, alt)]
    for i, r in enumerate(cases):
        for limits in ({}, {"scan_range_min": 0.05, "scan_range_max": 8.0}):
            pure, compiled = _both(impl, r, cfg, 0.0, A_INC, **limits)
            _assert_identical(pure, compiled, f"case {i} {limits}")


def test_long_runs_take_numpys_pairwise_summation(impl: Callable[[str], None]) -> None:
    """Objects of 8 to 300 beams (numpy sums over 8 and over 128 values in other orders):
    the mean ranges, hence every field, are still identical."""
    rng = np.random.default_rng(8)
    inc = 2.0 * math.pi / 3600
    for width in (7, 8, 9, 16, 17, 128, 129, 130, 200, 300):
        r = np.full(3600, 9.0)
        r[1000:1000 + width] = 3.0 + rng.normal(0.0, 0.004, width)
        r[3600 - width:] = 3.0 + rng.normal(0.0, 0.004, width)  # a run ending the scan
        for m in METHODS:
            cfg = dataclasses.replace(DetectorConfig(), method=m, rod_diameter_m=1.0,
                                      diameter_tolerance_m=1.0, max_range_m=20.0)
            pure, compiled = _both(impl, r, cfg, 0.0, inc)
            _assert_identical(pure, compiled, f"width {width} {m}")
            assert len(pure["points"]) >= 1


_beam = st.one_of(st.floats(0.0, 12.0), st.sampled_from(_weird))


@st.composite
def _scans(draw: st.DrawFn) -> tuple[np.ndarray, float, float, DetectorConfig, dict[str, float]]:
    n = draw(st.integers(0, 400))
    inc = draw(st.floats(1e-3, min(0.02, 6.0 / max(n - 1, 1))))  # at most a full turn
    if draw(st.booleans()):
        beams = draw(st.lists(st.integers(0, max(n - 1, 0)), max_size=8))
        r = _rod_ranges(n, inc, beams, r=draw(st.floats(0.3, 7.0)),
                        back=draw(st.sampled_from([6.0, 9.0, math.inf, math.nan])))
        idx = draw(st.lists(st.integers(0, max(n - 1, 0)), max_size=30))
        if n:
            r[idx] = draw(st.lists(_beam, min_size=len(idx), max_size=len(idx)))
    else:
        r = np.array(draw(st.lists(_beam, min_size=n, max_size=n)), dtype=np.float64)
    cfg = dataclasses.replace(
        DetectorConfig(), method=draw(st.sampled_from(METHODS)),
        max_skipped_beams=draw(st.integers(0, 3)),
        cluster_line_tolerance_m=draw(st.sampled_from([0.0, 0.03])),
        diameter_tolerance_m=draw(st.sampled_from([0.005, 0.05])))
    limits: dict[str, float] = {}
    if draw(st.booleans()):
        limits = {"scan_range_min": draw(st.sampled_from([0.0, 0.05, 0.5])),
                  "scan_range_max": draw(st.sampled_from([4.0, 8.0, math.inf]))}
    return r, -0.5 * max(n - 1, 0) * inc, inc, cfg, limits


@settings(max_examples=400, deadline=None)
@given(_scans())
def test_any_scan_gives_identical_rods(scan: tuple[np.ndarray, float, float, DetectorConfig,
                                                   dict[str, float]]) -> None:
    r, a_min, a_inc, cfg, limits = scan
    out, saved = [], detector_base.IMPLEMENTATION  # (hypothesis: no function-scoped fixtures)
    try:
        for name in ("pure", "compiled"):
            detector_base.IMPLEMENTATION = name
            out.append(_fields(detect_rods(r, a_min, a_inc, cfg, **limits)))
    finally:
        detector_base.IMPLEMENTATION = saved
    _assert_identical(out[0], out[1], f"{cfg.method} {limits}")


def _groups(rng: np.random.Generator, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points on noisy arcs (some straight, some duplicated) of random circles, per group."""
    xs, ys = [], []
    for c in counts:
        kind = rng.integers(4)
        t = np.sort(rng.uniform(-1.0, 1.0, c)) * rng.uniform(0.05, 1.5)
        cx, cy, rad = rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(0.01, 3.0)
        if kind == 0:  # a straight run: no curvature
            x, y = cx + t, cy + 0.5 * t
        elif kind == 1:  # one point repeated
            x, y = np.full(c, cx), np.full(c, cy)
        else:
            noise = rng.normal(0.0, 0.01 if kind == 2 else 0.0, (2, c))
            x, y = cx + rad * np.cos(t) + noise[0], cy + rad * np.sin(t) + noise[1]
        xs.append(x)
        ys.append(y)
    return np.concatenate(xs), np.concatenate(ys)


def test_fit_circles_and_rod_diameters_are_identical(impl: Callable[[str], None]) -> None:
    """Groups of 1 to 300 points (the pairwise sum's 8 and 128 boundaries), straight and
    repeated points (invalid fits), NaN points, open and closed diameter bounds."""
    rng = np.random.default_rng(21)
    for trial in range(200):
        counts = rng.integers(1, 12 if trial % 2 else 300, size=rng.integers(1, 8))
        x, y = _groups(rng, counts)
        if trial % 10 == 0:
            x[rng.integers(x.size)] = np.nan
        k = counts.size
        r_mean = rng.uniform(0.3, 8.0, k)
        d_lo = rng.uniform(0.0, 0.1, k)
        d_hi = np.where(rng.random(k) < 0.3, np.inf, d_lo + rng.uniform(0.0, 0.2, k))
        middle = rng.uniform(0.0, 0.2, k)
        sigma = float(rng.choice([0.0, 0.01, 0.1]))
        res = {}
        for name in ("pure", "compiled"):
            impl(name)
            centre, rho, factor, ok = fit_circles(x, y, counts)
            est, sig = rod_diameters(x, y, counts, r_mean, d_lo, d_hi, middle, sigma)
            res[name] = {"centre": centre, "rho": rho, "factor": factor, "ok": ok, "est": est,
                         "sigma": sig}
        _assert_identical(res["pure"], res["compiled"], f"trial {trial} counts {counts}")


def test_a_group_without_points_falls_back_to_the_numpy_code(
        impl: Callable[[str], None]) -> None:
    """The compiled code takes counts >= 1 only; a zero count runs the numpy code."""
    x, y = np.array([0.0, 1.0, 2.0, 3.0]), np.array([0.0, 1.0, 0.0, 1.0])
    counts = np.array([3, 0, 1])
    res = []
    for name in ("pure", "compiled"):
        impl(name)
        with np.errstate(divide="ignore", invalid="ignore"):  # the empty group: 0/0
            res.append([np.asarray(a) for a in fit_circles(x, y, counts)])
    for p, c in zip(res[0], res[1], strict=True):
        assert np.array_equal(p, c, equal_nan=True)
