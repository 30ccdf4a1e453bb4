"""Landmark detector core on exact synthetic scans: hand-derived values, scenes, statistics.

The scenes are ray-cast here (circles and segments, exact) so that every test controls
its geometry: a rod in front of a wall, two rods 20 cm apart, a rod at the scan edge,
box corners, wall ends, noise sigma = 1 cm.
"""

from __future__ import annotations

import math
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agv_msgs_py.config import ConfigError, config_from_mapping
from agv_msgs_py.geometry import transform_points
from agv_slam.detector import detect_cluster, detect_landmarks, detect_rods, detect_spike
from agv_slam.detector_base import DetectorConfig, ScanError, validate_scan
from agv_slam.rod_fit import diameter_bounds, diameter_from_extent, fit_circles

N_BEAMS = 361
INC = math.pi / 360.0  # 0.5 deg
ANGLE_MIN = -math.pi / 2.0
ANGLES = ANGLE_MIN + INC * np.arange(N_BEAMS)
ROD_D = 0.05
METHODS = ("cluster", "spike")


# --- exact synthetic scans -------------------------------------------------------------
@dataclass
class Scene:
    """Rods (N, 3: x, y, diameter) and wall segments (M, 4: x1, y1, x2, y2) in the world."""

    rods: list[tuple[float, float, float]] = field(default_factory=list)
    segments: list[tuple[float, float, float, float]] = field(default_factory=list)

    def rod(self, x: float, y: float, d: float = ROD_D) -> Scene:
        self.rods.append((x, y, d))
        return self

    def wall(self, x1: float, y1: float, x2: float, y2: float) -> Scene:
        self.segments.append((x1, y1, x2, y2))
        return self

    def box(self, cx: float, cy: float, w: float, h: float, yaw: float = 0.0) -> Scene:
        c, s = math.cos(yaw), math.sin(yaw)
        pts = [(cx + c * dx - s * dy, cy + s * dx + c * dy)
               for dx, dy in ((-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2))]
        for i in range(4):
            self.wall(*pts[i], *pts[(i + 1) % 4])
        return self

    @property
    def rod_xy(self) -> np.ndarray:
        return np.array([(x, y) for x, y, _ in self.rods]).reshape(-1, 2)


def cast(scene: Scene, pose=(0.0, 0.0, 0.0), angles=ANGLES, max_range: float = 30.0):
    """Exact ranges and the id of what each beam hit (rod index, -1 wall, -2 nothing)."""
    x, y, yaw = pose
    a = yaw + np.asarray(angles, dtype=float)
    ux, uy = np.cos(a), np.sin(a)
    best = np.full(a.size, np.inf)
    ids = np.full(a.size, -2)
    for k, (cx, cy, d) in enumerate(scene.rods):
        px, py = x - cx, y - cy
        b = ux * px + uy * py
        disc = b * b - (px * px + py * py - d * d / 4.0)
        with np.errstate(invalid="ignore"):
            t = -b - np.sqrt(disc)
        t = np.where((disc >= 0.0) & (t > 0.0), t, np.inf)
        closer = t < best
        best[closer], ids[closer] = t[closer], k
    for x1, y1, x2, y2 in scene.segments:
        ex, ey = x2 - x1, y2 - y1
        den = ux * ey - uy * ex
        wx, wy = x1 - x, y1 - y
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (wx * ey - wy * ex) / den
            s = (wx * uy - wy * ux) / den
        t = np.where((np.abs(den) > 1e-12) & (t > 0.0) & (s >= 0.0) & (s <= 1.0), t, np.inf)
        closer = t < best
        best[closer], ids[closer] = t[closer], -1
    far = best > max_range
    best[far], ids[far] = np.inf, -2
    return best, ids


def noisy(ranges: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    out = ranges.copy()
    hit = np.isfinite(out)
    out[hit] += rng.normal(0.0, sigma, int(hit.sum()))
    return out


def detect(scene: Scene, method: str = "cluster", pose=(0.0, 0.0, 0.0), sigma: float = 0.0,
           rng: np.random.Generator | None = None, **cfg_kw) -> np.ndarray:
    """Detections in the world frame."""
    r, _ = cast(scene, pose)
    if sigma > 0.0:
        r = noisy(r, sigma, rng or np.random.default_rng(0))
    pts = detect_landmarks(r, ANGLE_MIN, INC, DetectorConfig(method=method, **cfg_kw))
    return transform_points(pose, pts)


def match(detections: np.ndarray, truth: np.ndarray, radius: float = 0.1,
          matched: list[int] | None = None):
    """Greedy nearest matching: (true positives, false positives, errors per matched rod).

    ``matched`` (optional) receives the index of the rod each error belongs to.
    """
    errors, used = [], []
    fp = 0
    for p in detections:
        if len(truth) == 0:
            fp += 1
            continue
        d = np.hypot(*(truth - p).T)
        k = int(np.argmin(d))
        if d[k] <= radius and k not in used:
            used.append(k)
            errors.append(float(d[k]))
        else:
            fp += 1
    if matched is not None:
        matched.extend(used)
    return len(used), fp, np.array(errors)


# --- hand-derived values ---------------------------------------------------------------
@pytest.mark.parametrize("method", METHODS)
def test_single_beam_spike_centre_is_range_plus_mean_depth(method):
    # 7 beams 0.1 rad apart; beam 3 (bearing 0.3 rad) hits at 2 m, the rest at 5 m.
    # The beam spacing 2 m * 0.1 = 20 cm exceeds the rod diameter, so the beam's offset
    # on the rod is uniform over [-R, R] and the mean depth to the centre is pi*R/4.
    r = np.array([5.0, 5.0, 5.0, 2.0, 5.0, 5.0, 5.0])
    cfg = DetectorConfig(method=method, cluster_breakpoint_angle_rad=0.5)
    pts = detect_landmarks(r, 0.0, 0.1, cfg)
    rc = 2.0 + math.pi * 0.025 / 4.0
    np.testing.assert_allclose(pts, [[rc * math.cos(0.3), rc * math.sin(0.3)]], atol=1e-12)


def test_spike_thresholds_two_sided_and_one_sided():
    cfg = DetectorConfig(method="spike", spike_threshold_m=0.5, spike_one_side_threshold_m=0.3,
                         spike_merge_gap_m=0.1)
    base = np.full(9, 5.0)
    # (5 - 4.76) + (5 - 4.76) = 0.48 <= 0.5 and each side 0.24 <= 0.3: no spike
    r = base.copy()
    r[4] = 4.76
    assert detect_spike(r, 0.0, 0.1, cfg).shape == (0, 2)
    # 0.26 + 0.26 = 0.52 > 0.5: a spike, though no side alone exceeds 0.3
    r[4] = 4.74
    assert detect_spike(r, 0.0, 0.1, cfg).shape == (1, 2)
    # one side alone: a step of 0.35 m down to beam 5, whose right neighbour is 0.14 m
    # farther (0.35 + 0.14 <= 0.5; not linked, 0.14 > the merge gap): a one-beam object
    r = base.copy()
    r[5], r[6] = 4.65, 4.79
    pts = detect_spike(r, 0.0, 0.1, cfg)
    assert pts.shape == (1, 2)
    assert math.atan2(pts[0, 1], pts[0, 0]) == pytest.approx(0.5)  # beam 5
    # the same step down to the end of the array: an object 4 beams (3 x 0.1 rad at
    # 4.65 m, D_min = 2·4.65·sin(0.15) = 1.39 m) wide is no rod, though it spikes
    r = base.copy()
    r[5:] = 4.65
    assert detect_spike(r, 0.0, 0.1, cfg).shape == (0, 2)


def test_spike_merges_the_edges_of_a_wide_rod_into_one_landmark():
    # a rod at 1 m covers ~6 beams: the textbook rule fires at both edges
    scene = Scene().rod(1.0, 0.0)
    r, ids = cast(scene)
    assert np.count_nonzero(ids == 0) >= 5
    pts = detect_spike(r, ANGLE_MIN, INC, DetectorConfig(method="spike"))
    assert pts.shape == (1, 2)
    assert np.hypot(*(pts[0] - [1.0, 0.0])) < 0.005


@pytest.mark.parametrize("method", METHODS)
def test_noise_free_rods_in_the_open_are_found_to_millimetres(method):
    scene = Scene()
    for rng_m, bearing in ((0.6, -1.2), (1.5, -0.5), (3.0, 0.1), (4.5, 0.7), (7.0, 1.3)):
        scene.rod(rng_m * math.cos(bearing), rng_m * math.sin(bearing))
    pts = detect(scene, method)
    tp, fp, err = match(pts, scene.rod_xy)
    assert (tp, fp) == (5, 0)
    # the residual is the bearing quantization (< half a beam spacing laterally)
    assert err.max() < 0.5 * 7.0 * INC + 0.003


def test_centre_bearing_is_the_mean_bearing_and_depth_removes_the_range_bias():
    # symmetric case: the rod centred on beam 180 at 2 m is hit by beams 179..181
    scene = Scene().rod(2.0, 0.0)
    r, ids = cast(scene)
    assert list(np.flatnonzero(ids == 0)) == [179, 180, 181]
    pts = detect_cluster(r, ANGLE_MIN, INC, DetectorConfig())
    assert pts[0, 1] == pytest.approx(0.0, abs=1e-12)
    naive = r[179:182].mean() + 0.025  # "mean range + R"
    assert abs(pts[0, 0] - 2.0) < 0.3 * abs(naive - 2.0)


# --- scenes ----------------------------------------------------------------------------
@pytest.mark.parametrize("method", METHODS)
def test_rod_in_front_of_a_wall(method):
    scene = Scene().rod(3.0, 0.3).wall(3.5, -3.0, 3.5, 3.0)
    pts = detect(scene, method, sigma=0.01)
    tp, fp, err = match(pts, scene.rod_xy)
    assert tp == 1 and err[0] < 0.02
    if method == "cluster":
        assert fp == 0


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("distance", [1.5, 3.0, 5.0])
def test_two_rods_20cm_apart_are_two_landmarks(method, distance):
    scene = Scene().rod(distance, -0.1).rod(distance, 0.1)
    pts = detect(scene, method)
    tp, fp, err = match(pts, scene.rod_xy, radius=0.05)
    assert (tp, fp) == (2, 0)
    assert err.max() < 0.02


def test_rod_at_the_scan_edge():
    cfg = DetectorConfig()
    # centre on the last beam's bearing (+90 deg): half the rod is outside the field of view
    cut = Scene().rod(0.0, 2.0)
    r, ids = cast(cut)
    assert ids[-1] == 0
    assert detect_cluster(r, ANGLE_MIN, INC, cfg).shape == (0, 2)
    # a few beams inside the edge, with a no-return beam beyond it: fully seen, detected
    b = math.pi / 2 - 4 * INC
    inside = Scene().rod(2.0 * math.cos(b), 2.0 * math.sin(b))
    r, ids = cast(inside)
    assert list(np.flatnonzero(ids == 0)) == [N_BEAMS - 6, N_BEAMS - 5, N_BEAMS - 4]
    tp, fp, err = match(detect(inside), inside.rod_xy)
    assert (tp, fp) == (1, 0) and err[0] < 0.01


@pytest.mark.parametrize("yaw", [0.0, 0.3, math.pi / 4, 1.0])
@pytest.mark.parametrize("size", [(0.4, 0.4), (1.2, 0.8), (0.3, 0.15)])
def test_box_corners_are_not_landmarks_in_cluster_mode(yaw, size):
    scene = Scene()
    for cx, cy in ((2.0, -1.5), (3.0, 1.0), (5.0, -3.0), (6.0, 3.0)):
        scene.box(cx, cy, *size, yaw=yaw)
    for seed in range(3):
        assert detect(scene, sigma=0.01, rng=np.random.default_rng(seed)).shape == (0, 2)


@pytest.mark.parametrize("offset", [0.3, 0.6, 1.0, 2.0])
def test_wall_ends_are_not_landmarks_in_cluster_mode(offset):
    # walls running away from the laser: their near ends are seen at grazing incidence
    scene = (Scene().wall(2.0, offset, 7.5, offset).wall(1.0, -offset, 6.0, -offset)
             .wall(3.0, 2.5 + offset, 3.0, 6.0))  # and one wall end seen edge-on
    for seed in range(5):
        pts = detect(scene, sigma=0.01, rng=np.random.default_rng(seed))
        assert pts.shape == (0, 2), pts


def test_the_textbook_spike_rule_reports_walls_seen_at_grazing_incidence():
    # documented weakness of the paper's method (why cluster is the default): along a
    # wall running away from the laser the range grows by more than the merge gap from
    # beam to beam, so each beam is a one-beam object; the nearest one, at the wall's
    # end, stands in front of both neighbours and spikes
    grazing = Scene().wall(2.96, 3.12, 5.6, 5.41)  # seen 46-44 deg left, end-on at 4.3 m
    pts = detect(grazing, "spike")
    assert pts.shape == (1, 2) and np.hypot(*(pts[0] - [2.96, 3.12])) < 0.07
    assert detect(grazing, "cluster").shape == (0, 2)  # its line test
    # a wall seen head-on is one object, 2 m wide: its end spikes but is no rod
    head_on = Scene().wall(2.0, 1.0, 2.0, 3.0)
    assert detect(head_on, "spike").shape == (0, 2)
    assert detect(head_on, "cluster").shape == (0, 2)


@pytest.mark.parametrize("method", METHODS)
def test_invalid_beams_are_ignored(method):
    scene = Scene().rod(2.0, 0.0).rod(3.0, 2.0).rod(4.0, -2.5)
    r, ids = cast(scene)
    clean = detect_landmarks(r, ANGLE_MIN, INC, DetectorConfig(method=method))
    assert clean.shape == (3, 2)
    bad = r.copy()
    bad[10:15] = np.nan
    bad[40] = -np.inf
    bad[41] = -3.0
    bad[42] = 0.0
    bad[60:63] = 1e6  # over range: no return
    bad[300] = 0.01  # below min range
    inside = np.flatnonzero(ids == 0)
    bad[inside[1]] = np.nan  # one unknown beam inside a rod
    pts = detect_landmarks(bad, ANGLE_MIN, INC, DetectorConfig(method=method))
    tp, fp, err = match(pts, scene.rod_xy)
    assert (tp, fp) == (3, 0)
    assert err.max() < 0.01


def test_cluster_bridges_one_unknown_beam_but_not_a_hidden_neighbour():
    cfg = DetectorConfig(max_skipped_beams=1)
    scene = Scene().rod(2.0, 0.0).wall(4.0, -3.0, 4.0, 3.0)
    r, ids = cast(scene)
    hits = np.flatnonzero(ids == 0)
    one = r.copy()
    one[hits[-1] + 1] = np.nan  # neighbour hidden by one NaN: the next beam decides
    assert detect_cluster(one, ANGLE_MIN, INC, cfg).shape == (1, 2)
    many = r.copy()
    many[hits[-1] + 1: hits[-1] + 6] = np.nan  # 5 unknown beams: extent unknown
    assert detect_cluster(many, ANGLE_MIN, INC, cfg).shape == (0, 2)


def test_scan_range_limits_narrow_the_configured_ones():
    scene = Scene().rod(2.0, 0.0).rod(6.0, 1.0)
    r, _ = cast(scene)
    cfg = DetectorConfig(max_range_m=8.0)
    assert detect_landmarks(r, ANGLE_MIN, INC, cfg).shape == (2, 2)
    pts = detect_landmarks(r, ANGLE_MIN, INC, cfg, scan_range_max=5.0)
    assert pts.shape == (1, 2) and pts[0, 0] == pytest.approx(2.0, abs=0.01)


@pytest.mark.parametrize("method", METHODS)
def test_a_surface_crossing_max_range_is_not_cut_into_rods(method):
    # Issues 4/5/7: a wall face at ~8 m, seen nearly head-on, with sigma = 1 cm noise.
    # Cutting the scan at max_range_m made every return just short of 8 m a lone hit
    # between "no-return" beams, i.e. a rod-sized object in front of nothing.
    scene = Scene().wall(8.0, -3.0, 8.0, 3.0).rod(3.0, 0.5)
    cfg = DetectorConfig(method=method, max_range_m=8.0)
    rng = np.random.default_rng(3)
    r, _ = cast(scene)
    for _ in range(20):
        pts = detect_landmarks(noisy(r, 0.01, rng), ANGLE_MIN, INC, cfg, scan_range_max=20.0)
        tp, fp, err = match(pts, scene.rod_xy)
        assert (tp, fp) == (1, 0)
        assert err[0] < 0.02


def test_a_rod_beyond_max_range_in_front_of_a_far_wall_is_not_reported():
    scene = Scene().rod(8.5, 0.0).rod(4.0, -1.0).wall(12.0, -9.0, 12.0, 9.0)
    r, _ = cast(scene)
    for method in METHODS:
        pts = detect_landmarks(r, ANGLE_MIN, INC, DetectorConfig(method=method, max_range_m=8.0),
                               scan_range_max=20.0)
        assert pts.shape == (1, 2) and pts[0, 0] == pytest.approx(4.0, abs=0.03)


@pytest.mark.parametrize("method", METHODS)
def test_a_surface_at_the_scans_own_range_limit_gives_no_rods(method):
    # The sensor's range_max cuts the same way: beyond it is "no return" for real, so a
    # return within the gap (cluster) / the one-sided threshold (spike) of that limit may be
    # a surface that goes on unseen and is not reported.
    scene = Scene().wall(7.0, -3.0, 7.0, 3.0).rod(3.0, 0.5)
    rng = np.random.default_rng(4)
    r, _ = cast(scene)
    cfg = DetectorConfig(method=method, max_range_m=10.0)
    for _ in range(20):
        noisy_r = noisy(r, 0.01, rng)
        noisy_r[noisy_r > 7.0] = np.inf  # a 7 m sensor
        pts = detect_landmarks(noisy_r, ANGLE_MIN, INC, cfg, scan_range_max=7.0)
        tp, fp, _ = match(pts, scene.rod_xy)
        assert (tp, fp) == (1, 0)


def test_cluster_a_rod_well_short_of_the_scan_limit_in_front_of_no_return_is_kept():
    scene = Scene().rod(4.0, 0.0)  # nothing behind: both neighbours are no-return beams
    r, _ = cast(scene, max_range=7.0)
    pts = detect_cluster(r, ANGLE_MIN, INC, DetectorConfig(max_range_m=10.0), scan_range_max=7.0)
    assert pts.shape == (1, 2) and pts[0, 0] == pytest.approx(4.0, abs=0.02)
    # 6.8 m: within the gap (5 cm + 5.3 % of 6.8 m = 41 cm) of the 7 m limit: ambiguous
    r, _ = cast(Scene().rod(6.8, 0.0), max_range=7.0)
    assert detect_cluster(r, ANGLE_MIN, INC, DetectorConfig(max_range_m=10.0),
                          scan_range_max=7.0).shape == (0, 2)


@pytest.mark.parametrize("method", METHODS)
def test_a_lone_dropout_on_a_wall_does_not_make_a_rod(method):
    scene = Scene().box(0.0, 0.0, 6.0, 8.0).rod(2.0, -0.5)  # a closed room: no wall ends
    r, ids = cast(scene)
    wall = np.flatnonzero(ids == -1)
    bad = r.copy()
    bad[wall[100]] = bad[wall[102]] = np.inf  # wall[101] alone between two dropouts
    bad[wall[200]] = np.inf
    rod = np.flatnonzero(ids == 0)
    bad[rod[-1] + 1] = np.inf  # a dropout right next to the rod: the next beam decides
    pts = detect_landmarks(bad, ANGLE_MIN, INC, DetectorConfig(method=method),
                           scan_range_max=20.0)
    tp, fp, err = match(pts, scene.rod_xy)
    assert (tp, fp) == (1, 0)
    assert err[0] < 0.01


@pytest.mark.parametrize("method", METHODS)
def test_empty_and_all_invalid_scans_give_no_landmarks(method):
    cfg = DetectorConfig(method=method)
    for r in (np.zeros(0), np.full(361, np.inf), np.full(361, np.nan), np.full(361, -np.inf)):
        assert detect_landmarks(r, ANGLE_MIN, INC, cfg).shape == (0, 2)


# --- shape: diameter bounds, estimate, rejection ----------------------------------------
DEG = math.pi / 180.0


def scan_at(inc: float, scene: Scene, sigma: float = 0.0, rng=None):
    """(ranges, angle_min) of a 180 deg scan with increment ``inc`` [rad]."""
    n = int(round(math.pi / inc)) + 1
    r, _ = cast(scene, angles=ANGLE_MIN + inc * np.arange(n))
    return (noisy(r, sigma, rng) if sigma > 0.0 else r), ANGLE_MIN


def circle_in_front_of_a_wall(d: float, dist: float, bearing: float) -> Scene:
    """A circle of diameter d, centre ``dist`` away at ``bearing`` (|bearing| <= 0.5 rad),
    and a wall 2 m behind it within ±0.7 rad (none seen at grazing incidence, where the
    spike rule fires on every beam)."""
    scene = Scene().rod(dist * math.cos(bearing), dist * math.sin(bearing), d)
    half = (dist + 2.0) * math.tan(0.7)
    return scene.wall(dist + 2.0, -half, dist + 2.0, half)


def test_diameter_bounds_hand_derived():
    # two beams 1 deg apart at a mean range of 3 m, the neighbours 3 deg apart passed it:
    # D_min = 2·3·sin(0.5 deg) = 0.052360, D_max = 2·3·s/(1 - s), s = sin(1.5 deg) = 0.026177
    lo, hi = diameter_bounds(np.array([3.0]), np.array([DEG]), np.array([3.0 * DEG]))
    assert lo[0] == pytest.approx(0.0523596, abs=1e-6)
    assert hi[0] == pytest.approx(6.0 * 0.0261769 / (1.0 - 0.0261769), abs=1e-6)
    assert hi[0] == pytest.approx(0.161284, abs=1e-5)
    # one beam: no lower bound; an open side (or half a turn): no upper bound
    lo, hi = diameter_bounds(np.array([2.0, 2.0]), np.array([0.0, 0.0]),
                             np.array([math.inf, math.pi]))
    assert list(lo) == [0.0, 0.0] and list(hi) == [math.inf, math.inf]
    # the middle extent of a lone beam 0.1 rad from its neighbours, at 2 m:
    # D = 2·2·sin(0.05) / (1 - (pi/4)·sin(0.05)) = 0.1999167 / 0.9607465
    assert diameter_from_extent(np.array([2.0]), np.array([0.1]))[0] == pytest.approx(
        0.208085, abs=1e-6)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("inc", [0.5 * DEG, 1.0 * DEG], ids=["0.5deg", "1deg"])
def test_bounds_contain_the_true_diameter_of_any_circle(method, inc):
    """Noise-free invariant D_min <= D <= D_max, and the estimate lies between them.

    The spike rule may cut a wide circle into runs (its flanks, seen at grazing
    incidence, step by more than the merge gap); only a run in front of both neighbours
    is reported. Its D_min holds for the circle it is part of; its D_max, from
    neighbours that may have hit the circle's flanks, bounds only the part.
    """
    rng = np.random.default_rng(5)
    cfg = DetectorConfig(method=method, diameter_tolerance_m=1.0)  # every candidate
    checked = 0
    for _ in range(300):
        d, dist = rng.uniform(0.02, 0.4), rng.uniform(0.5, 7.5)
        scene = circle_in_front_of_a_wall(d, dist, rng.uniform(-0.5, 0.5))
        r, amin = scan_at(inc, scene)
        rods = detect_rods(r, amin, inc, cfg)
        if len(rods) == 0:
            continue  # missed by every beam, or merged with the wall
        own = np.hypot(*(rods.points - scene.rod_xy[0]).T) <= d  # not the wall's ends
        if not own.any():
            continue
        checked += 1
        assert method == "spike" or own.sum() == 1
        assert np.all(rods.diameter_min_m[own] <= d + 1e-9)
        assert method == "spike" or np.all(rods.diameter_max_m[own] >= d - 1e-9)
        assert np.all(rods.diameter_min_m <= rods.diameter_m)
        assert np.all(rods.diameter_m <= rods.diameter_max_m)
    assert checked >= 200


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize(("inc", "sigma"), [(0.5 * DEG, 0.01), (1.0 * DEG, 0.02)],
                         ids=["0.5deg-1cm", "1deg-2cm"])
@pytest.mark.parametrize("dist", [1.0, 3.0, 6.0])
def test_a_5cm_rod_is_accepted_wherever_a_beam_hits_it(method, inc, sigma, dist):
    rng = np.random.default_rng(int(dist * 10))
    cfg = DetectorConfig(method=method, range_sigma_m=sigma)
    hit = found = 0
    for _ in range(200):
        scene = circle_in_front_of_a_wall(ROD_D, dist, rng.uniform(-0.5, 0.5))
        clean, amin = scan_at(inc, scene)
        n_beams = int(np.count_nonzero(clean < dist))
        if n_beams == 0:
            continue  # at 6 m a 5 cm rod (0.48 deg) falls between 1 deg beams half the time
        hit += 1
        r, _ = scan_at(inc, scene, sigma, rng)
        rods = detect_rods(r, amin, inc, cfg)
        tp, fp, err = match(rods.points, scene.rod_xy)
        found += tp
        assert fp == 0
        if tp:
            # all its beams (spike: noise may split off an edge beam, a step > merge gap)
            assert rods.beams[0] == n_beams or (method == "spike" and rods.beams[0] >= 1)
    assert hit >= 80
    assert found == hit


# What the bounds guarantee, noise-free: an object of diameter D at centre distance c
# subtends a = 2·asin(D/2c), so it is hit by at least floor(a/inc) beams; n beams at mean
# range r give D_min = 2·r·sin((n-1)·inc/2), above 5.5 cm (rod + 5 mm tolerance) here:
#   12 cm leg, 1 deg:   1 m: a = 6.9 deg, n >= 6;  2 m: a = 3.4 deg, n >= 3, D_min >= 6.8 cm
#   12 cm leg, 0.5 deg: 3 m: a = 2.3 deg, n >= 4, D_min >= 2·2.94·sin(0.75 deg) = 7.7 cm
#   20 cm post, 1 deg:  4 m: a = 2.9 deg, n >= 2, D_min >= 2·3.9·sin(0.5 deg) = 6.8 cm
#   20 cm post, 0.5 deg: 6 m: a = 1.9 deg, n >= 3, D_min >= 2·5.9·sin(0.5 deg) = 10.3 cm
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize(("d", "inc", "dists"), [
    (0.12, 1.0 * DEG, (1.0, 1.5, 2.0)),
    (0.12, 0.5 * DEG, (1.0, 2.0, 3.0)),
    (0.20, 1.0 * DEG, (1.0, 2.5, 4.0)),
    (0.20, 0.5 * DEG, (2.0, 4.0, 6.0)),
    (0.30, 1.0 * DEG, (2.0, 4.0, 6.0)),
], ids=["leg-1deg", "leg-0.5deg", "post20-1deg", "post20-0.5deg", "post30-1deg"])
def test_legs_and_posts_are_rejected_where_the_beams_resolve_them(method, d, inc, dists):
    rng = np.random.default_rng(11)
    sigma = 0.02 if inc > 0.75 * DEG else 0.01
    cfg = DetectorConfig(method=method, range_sigma_m=sigma)
    for dist in dists:
        for _ in range(60):
            scene = circle_in_front_of_a_wall(d, dist, rng.uniform(-0.5, 0.5))
            r, amin = scan_at(inc, scene, sigma, rng)
            assert detect_rods(r, amin, inc, cfg).points.shape == (0, 2), (d, dist)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("inc", [0.5 * DEG, 1.0 * DEG], ids=["0.5deg", "1deg"])
def test_box_corners_are_rejected(method, inc):
    # a 40 cm x 40 cm box turned 45 deg shows a corner to the laser, 2-6 m away: its two
    # faces cover ~57 cm / range across the beams, many beams, far wider than a rod
    rng = np.random.default_rng(2)
    sigma = 0.02 if inc > 0.75 * DEG else 0.01
    cfg = DetectorConfig(method=method, range_sigma_m=sigma)
    for _ in range(80):
        dist, b = rng.uniform(2.0, 6.0), rng.uniform(-0.5, 0.5)
        scene = Scene().box(dist * math.cos(b), dist * math.sin(b), 0.4, 0.4, b + math.pi / 4)
        scene.wall(9.0, -6.3, 9.0, 6.3)  # within ±0.61 rad: not seen at grazing incidence
        r, amin = scan_at(inc, scene, sigma, rng)
        assert detect_rods(r, amin, inc, cfg).points.shape == (0, 2)


@pytest.mark.parametrize(("dist", "accepted"), [
    # 12 cm leg at 1 deg, centre 6 m away: a = 2·asin(0.06/6) = 1.146 deg, hit by 1 beam
    # with probability 2 - a/inc = 0.854 (indistinguishable from a rod), else by 2 beams
    # (D_min = 2·5.94·sin(0.5 deg) = 10.4 cm: rejected)
    (6.0, 2.0 - 2.0 * math.asin(0.06 / 6.0) / DEG),
    # at 3 m: a = 2.247 deg, 2 beams (D_min = 2·2.95·sin(0.5 deg) = 5.15 cm <= 5.5 cm:
    # accepted) with probability 3 - a/inc = 0.753, else 3 (D_min >= 10.3 cm)
    (3.0, 3.0 - 2.0 * math.asin(0.06 / 3.0) / DEG),
])
def test_where_one_scan_cannot_tell_a_leg_from_a_rod(dist, accepted):
    """The documented limit: beyond the resolving range the leg passes as often as the
    beam count predicts (its bounds still say what it may be, see diameter_max_m)."""
    rng = np.random.default_rng(8)
    inc = 1.0 * DEG
    n, passed = 1500, 0
    for _ in range(n):
        r, amin = scan_at(inc, circle_in_front_of_a_wall(0.12, dist, rng.uniform(-0.5, 0.5)))
        rods = detect_rods(r, amin, inc, DetectorConfig())
        passed += len(rods)
        if len(rods):
            assert rods.diameter_max_m[0] >= 0.12  # the bounds keep the truth
    assert passed / n == pytest.approx(accepted, abs=0.035)  # binomial sigma <= 0.013


def test_fit_circles_recovers_exact_circles_and_its_variance():
    # three groups: a 5 cm rod's front half-arc, a 20 cm post's 100 deg arc, a full circle
    groups = [((2.0, 0.3, 0.025), np.linspace(0.5 * math.pi, 1.5 * math.pi, 6)),
              ((1.0, -0.5, 0.10), np.linspace(2.3, 4.0, 9)),
              ((-1.0, 2.0, 0.5), np.arange(8) * (math.pi / 4.0))]
    x = np.concatenate([cx + r * np.cos(t) for (cx, _, r), t in groups])
    y = np.concatenate([cy + r * np.sin(t) for (_, cy, r), t in groups])
    counts = np.array([t.size for _, t in groups])
    centre, rho, factor, ok = fit_circles(x, y, counts)
    assert ok.all()
    np.testing.assert_allclose(centre, [[2.0, 0.3], [1.0, -0.5], [-1.0, 2.0]], atol=1e-9)
    np.testing.assert_allclose(rho, [0.025, 0.10, 0.5], atol=1e-9)
    # a full circle of n evenly spread points: JᵀJ = diag(n/2, n/2, n), var(ρ) = σ²/n
    assert factor[2] == pytest.approx(1.0 / 8.0, rel=1e-9)
    # collinear points, or too few, give no fit
    _, _, _, ok = fit_circles(np.array([0.0, 1.0, 2.0, 0.0, 1.0]),
                              np.array([1.0, 1.0, 1.0, 0.0, 1.0]), np.array([3, 2]))
    assert not ok.any()


@pytest.mark.parametrize(("d", "dist", "inc"), [(0.05, 1.0, 0.5 * DEG), (0.12, 1.5, 1.0 * DEG),
                                                (0.20, 2.0, 0.5 * DEG), (0.30, 4.0, 1.0 * DEG)])
def test_noise_free_diameters_with_three_beams_or_more_are_exact(d, dist, inc):
    # range_sigma_m = 0: exact ranges, the fit alone decides
    rng = np.random.default_rng(4)
    cfg = DetectorConfig(rod_diameter_m=d, range_sigma_m=0.0)
    for _ in range(20):
        r, amin = scan_at(inc, circle_in_front_of_a_wall(d, dist, rng.uniform(-0.5, 0.5)))
        rods = detect_rods(r, amin, inc, cfg)
        assert len(rods) == 1 and rods.beams[0] >= 3
        assert rods.diameter_m[0] == pytest.approx(d, abs=1e-3)


@pytest.mark.parametrize(("inc", "sigma", "dist", "rms_cm"), [
    (0.5 * DEG, 0.01, 1.0, 0.6), (0.5 * DEG, 0.01, 3.0, 1.2), (1.0 * DEG, 0.02, 1.0, 1.0),
    (1.0 * DEG, 0.02, 2.0, 2.5), (1.0 * DEG, 0.02, 6.0, 6.5)])
def test_rod_diameter_estimate_within_its_stated_accuracy(inc, sigma, dist, rms_cm):
    """5 cm rods with range noise: the RMS error of diameter_m stays below ``rms_cm``
    (measured 0.40, 0.82, 0.63, 1.73, 5.5 cm), diameter_sigma_m never exceeds the spread
    (D_max - D_min)/sqrt(12) of the bounds, and the truth lies within 3 diameter_sigma_m
    in at least 95 % of the scans. At 6 m a 1 deg scan hits the rod with one beam, whose
    bounds are [0, 2·r·sin(inc)/(1 - sin(inc))] = [0, 21 cm]: the estimate is their
    middle extent, 10.5 cm, whatever the rod — one beam does not measure a size."""
    rng = np.random.default_rng(6)
    cfg = DetectorConfig(range_sigma_m=sigma)
    err, sig = [], []
    for _ in range(300):
        r, amin = scan_at(inc, circle_in_front_of_a_wall(ROD_D, dist, rng.uniform(-0.5, 0.5)),
                          sigma, rng)
        rods = detect_rods(r, amin, inc, cfg)
        if len(rods) == 1:
            err.append(rods.diameter_m[0] - ROD_D)
            sig.append(rods.diameter_sigma_m[0])
            assert sig[-1] <= (rods.diameter_max_m[0] - rods.diameter_min_m[0]) / math.sqrt(12)
    err_a, sig_a = np.array(err), np.array(sig)
    assert err_a.size >= 100
    assert math.sqrt(np.mean(err_a ** 2)) * 100 <= rms_cm
    assert np.mean(np.abs(err_a) <= 3.0 * sig_a) >= 0.95


# --- failure paths ---------------------------------------------------------------------
@pytest.mark.parametrize("inc", [0.0, -0.01, math.nan, math.inf])
def test_bad_increment_raises(inc):
    with pytest.raises(ScanError, match="angle_increment") as info:
        detect_landmarks(np.ones(10), 0.0, inc, DetectorConfig())
    assert info.value.cause == "bad_increment"


def test_bad_shapes_and_angles_raise():
    with pytest.raises(ScanError, match="one-dimensional"):
        detect_landmarks(np.ones((2, 5)), 0.0, 0.01, DetectorConfig())
    with pytest.raises(ScanError, match="non-finite angle_min"):
        detect_landmarks(np.ones(5), math.nan, 0.01, DetectorConfig())
    with pytest.raises(ScanError, match="full turn"):
        detect_landmarks(np.ones(1000), 0.0, 0.01, DetectorConfig())
    with pytest.raises(ScanError, match="breakpoint angle"):
        detect_cluster(np.ones(10), 0.0, 0.2, DetectorConfig(cluster_breakpoint_angle_rad=0.1))


def test_validate_scan():
    validate_scan(361, -math.pi / 2, math.pi / 2, math.pi / 360)  # consistent
    # float32 rounding of the message fields is tolerated
    validate_scan(361, float(np.float32(-math.pi / 2)), float(np.float32(math.pi / 2)),
                  float(np.float32(math.pi / 360)))
    with pytest.raises(ScanError, match=r"361 ranges but .* imply 721 beams") as info:
        validate_scan(361, -math.pi / 2, math.pi / 2, math.pi / 720)
    assert info.value.cause == "beam_count_mismatch"
    with pytest.raises(ScanError, match="no ranges"):
        validate_scan(0, 0.0, 0.0, 0.01)
    with pytest.raises(ScanError, match="angle_increment"):
        validate_scan(361, -1.0, 1.0, 0.0)
    with pytest.raises(ScanError, match="non-finite"):
        validate_scan(361, -1.0, math.inf, 0.01)


def test_config_validation():
    with pytest.raises(ConfigError, match="min_range_m"):
        DetectorConfig(min_range_m=5.0, max_range_m=4.0)
    with pytest.raises(ConfigError, match="spike_one_side_threshold_m"):
        DetectorConfig(spike_threshold_m=0.2, spike_one_side_threshold_m=0.3)
    with pytest.raises(ConfigError, match="spike_merge_gap_m"):
        DetectorConfig(spike_merge_gap_m=0.3)
    with pytest.raises(ConfigError, match=r"'method'.*not one of"):
        DetectorConfig(method="hough")
    with pytest.raises(ConfigError, match="rod_diameter_m"):
        DetectorConfig(rod_diameter_m=-0.05)
    with pytest.raises(ConfigError, match="unknown parameter"):
        config_from_mapping(DetectorConfig, {"rod_diameter": 0.05})
    cfg = config_from_mapping(DetectorConfig, {"method": "spike", "max_range_m": 10})
    assert cfg.method == "spike" and cfg.max_range_m == 10.0


def test_shipped_yaml_loads_and_matches_the_defaults():
    from pathlib import Path

    from agv_msgs_py.config import load_ros_parameters

    path = Path(__file__).resolve().parents[1] / "config" / "landmark_detector.yaml"
    cfg = config_from_mapping(DetectorConfig, load_ros_parameters(str(path), "landmark_detector"))
    assert cfg == DetectorConfig()


# --- statistics ------------------------------------------------------------------------
def random_scene(rng: np.random.Generator, clutter: bool) -> tuple[Scene, list[int]]:
    """Rods at 0.5-8 m in the field of view (optionally walls and boxes behind them).

    Returns the scene and the indices of the rods that are detectable: hit by at least one
    beam, fully inside the field of view, and with 0.5 m clear behind them on both sides
    (a rod touching a wall is part of the wall for any scan-based detector).
    """
    scene = Scene()
    bearings: list[float] = []
    while len(scene.rods) < 8:
        rho, b = rng.uniform(0.5, 8.0), rng.uniform(-1.45, 1.45)
        if all(abs(b - o) > 0.08 for o in bearings):
            bearings.append(b)
            scene.rod(rho * math.cos(b), rho * math.sin(b))
    if clutter:
        scene.wall(9.0, -9.0, 9.0, 9.0).wall(-1.0, 8.5, 9.0, 8.5).wall(-1.0, -8.5, 9.0, -8.5)
        for _ in range(3):
            rho, b = rng.uniform(2.0, 7.0), rng.uniform(-1.3, 1.3)
            scene.box(rho * math.cos(b), rho * math.sin(b), rng.uniform(0.3, 1.2),
                      rng.uniform(0.3, 1.2), rng.uniform(0, math.pi))
    r, ids = cast(scene)
    detectable = []
    for k in range(len(scene.rods)):
        hits = np.flatnonzero(ids == k)
        if hits.size == 0 or hits[0] < 2 or hits[-1] > N_BEAMS - 3:
            continue
        rod_r = r[hits].max()
        if r[hits[0] - 1] > rod_r + 0.5 and r[hits[-1] + 1] > rod_r + 0.5:
            detectable.append(k)
    return scene, detectable


def pr_stats(method: str, clutter: bool, n_scenes: int = 60, sigma: float = 0.01):
    rng = np.random.default_rng(42)
    cfg = DetectorConfig(method=method)
    tp = fp = n_true = 0
    errors, ranges = [], []
    for _ in range(n_scenes):
        scene, detectable = random_scene(rng, clutter)
        r, _ = cast(scene)
        pts = detect_landmarks(noisy(r, sigma, rng), ANGLE_MIN, INC, cfg)
        truth = scene.rod_xy[detectable]
        # detections of rods that are not detectable (occluded, touching a box) are neither
        # true nor false positives
        others = np.delete(scene.rod_xy, detectable, axis=0)
        if len(others) and len(pts):
            gaps = np.linalg.norm(pts[:, None, :] - others[None, :, :], axis=2)
            pts = pts[gaps.min(axis=1) >= 0.1]
        used: list[int] = []
        t, f, err = match(pts, truth, matched=used)
        tp, fp, n_true = tp + t, fp + f, n_true + len(truth)
        errors.extend(err)
        ranges.extend(np.hypot(*truth[used].T) if used else [])
    return tp / max(tp + fp, 1), tp / n_true, np.array(errors), np.array(ranges)


@pytest.mark.parametrize("clutter", [False, True], ids=["open", "clutter"])
def test_precision_recall_and_centre_error_per_method(clutter):
    results = {m: pr_stats(m, clutter) for m in METHODS}
    prec_c, rec_c, err_c, rng_c = results["cluster"]
    prec_s, rec_s, err_s, _ = results["spike"]
    print(f"\n[{'clutter' if clutter else 'open'}] cluster P={prec_c:.3f} R={rec_c:.3f} "
          f"err mean={err_c.mean() * 100:.2f} cm median={np.median(err_c) * 100:.2f} cm "
          f"(<=5 m: {err_c[rng_c <= 5.0].mean() * 100:.2f} cm) | spike P={prec_s:.3f} "
          f"R={rec_s:.3f} err mean={err_s.mean() * 100:.2f} cm")
    assert rec_c >= 0.97
    assert prec_c >= 0.98
    assert rec_s >= 0.95
    assert prec_s >= 0.98  # its wall ends and box corners are wide objects: not rods
    # centre error at sigma = 1 cm within 8 m: rods hit by two or more beams (<= 5 m) to
    # well under a centimetre; a lone beam's lateral offset on the rod is unknown (+-R),
    # which bounds the single-beam error to ~1.5 cm whatever the estimator
    assert np.median(err_c) <= 0.01
    assert err_c[rng_c <= 5.0].mean() <= 0.01
    assert err_c.mean() <= 0.012
    assert np.percentile(err_c, 95) <= 0.03


# --- speed ---------------------------------------------------------------------------
def _python_lines(fn: Callable[[], object]) -> int:
    """Python lines executed by ``fn()`` (sys.settrace: deterministic, unlike a timer)."""
    count = 0

    def tracer(frame, event, arg):  # type: ignore[no-untyped-def]
        nonlocal count
        if event == "line":
            count += 1
        return tracer

    sys.settrace(tracer)
    try:
        fn()
    finally:
        sys.settrace(None)
    return count


@pytest.mark.parametrize("method", METHODS)
def test_vectorized_no_python_loop_over_beams(method):
    """The Python work per scan does not grow with the beam count: the same scene at 361
    and 3601 beams (10x) executes about the same number of Python lines (a per-beam loop
    would execute ~10x); the time per scan is measured by bench/bench_detector.py."""
    rng = np.random.default_rng(3)
    scene, _ = random_scene(rng, clutter=True)
    cfg = DetectorConfig(method=method)
    lines = []
    for n in (N_BEAMS, 10 * (N_BEAMS - 1) + 1):
        angles = np.linspace(ANGLE_MIN, -ANGLE_MIN, n)
        r = noisy(cast(scene, angles=angles)[0], 0.01, rng).astype(np.float32)
        inc = float(angles[1] - angles[0])
        assert detect_landmarks(r, ANGLE_MIN, inc, cfg).shape[0] >= 5
        lines.append(_python_lines(lambda r=r, inc=inc: detect_landmarks(r, ANGLE_MIN, inc, cfg)))
    print(f"\n{method}: {lines[0]} Python lines per 361-beam scan, {lines[1]} per 3601")
    assert lines[1] < 2.0 * lines[0]


# --- robustness ------------------------------------------------------------------------
_beam = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                  st.floats(min_value=0.0, max_value=12.0, width=32),
                  st.sampled_from([0.0, 2.0, 2.01, 5.0, math.inf, -math.inf, math.nan]))


@settings(max_examples=150, deadline=None)
@given(ranges=st.lists(_beam, min_size=0, max_size=400), method=st.sampled_from(METHODS),
       min_range=st.sampled_from([0.0, 0.05, 1.0]))
def test_any_ranges_give_finite_centres_within_the_range_limit(ranges, method, min_range):
    cfg = DetectorConfig(method=method, min_range_m=min_range)
    r = np.array(ranges, dtype=np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning from NaN/inf arithmetic either
        rods = detect_rods(r, -1.0, 0.005, cfg)
        diam, sigma = rods.diameter_m, rods.diameter_sigma_m
    pts = rods.points
    assert np.array_equal(pts, detect_landmarks(r, -1.0, 0.005, cfg))
    assert pts.ndim == 2 and pts.shape[1] == 2
    assert diam.shape == sigma.shape == rods.beams.shape == (len(pts),)
    assert np.all(rods.diameter_min_m <= diam) and np.all(diam <= rods.diameter_max_m)
    assert np.all(np.isfinite(diam)) and np.all(sigma >= 0.0) and np.all(rods.beams >= 1)
    assert np.isfinite(pts).all()
    dist = np.hypot(*pts.T)
    assert np.all(dist <= cfg.max_range_m + cfg.rod_diameter_m)
    assert np.all(dist >= min_range)
