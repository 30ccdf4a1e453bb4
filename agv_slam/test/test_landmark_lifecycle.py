"""Landmark existence (agv_slam/landmark_evidence.py, landmark_lifecycle.py) on hand-made
sequences of looks: the evidence of a look is log(Pd/Pf) matched, log((1-Pd)/(1-Pf)) missed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agv_msgs_py.config import ConfigError
from agv_slam.association import predicted_visible
from agv_slam.landmark_evidence import EvidenceModel, LandmarksConfig
from agv_slam.landmark_lifecycle import LandmarkLife
from agv_slam.slam_config import SlamConfig
from tests.support.evaluation import slam_config

#: a laser's profile: near rods always seen, far ones often between two beams
PROFILE = dict(range_edges_m=(0.2, 2.0, 4.0, 8.0), detection_probability=(0.99, 0.9, 0.3),
               false_probability=(0.01, 0.05, 0.2))


def _life(n: int, look_interval_s: float = 0.0, **cfg: object) -> LandmarkLife:
    ev = LandmarksConfig(**PROFILE, look_interval_s=look_interval_s)  # type: ignore[arg-type]
    life = LandmarkLife(slam_config(landmarks=ev, **cfg), 8)
    for i in range(n):
        life.added(i, ev.confirm_log_odds, 0.0)
    return life


def _looks(life: LandmarkLife, ranges: list[float], matched: list[int], k: int,
           t0: float = 0.0, dt: float = 0.1, visible: list[bool] | None = None) -> None:
    vis = np.ones(len(ranges), dtype=bool) if visible is None else np.array(visible)
    for s in range(k):
        life.record_scan(vis, list(matched), np.array(ranges, dtype=float), t0 + (s + 1) * dt)


def test_one_look_adds_the_log_likelihood_ratio_of_its_range_bin() -> None:
    life = _life(3)
    before = life.log_odds[:3].copy()
    _looks(life, [1.0, 3.0, 6.0], [0], 1)
    delta = life.log_odds[:3] - before
    assert delta[0] == pytest.approx(math.log(0.99 / 0.01))
    assert delta[1] == pytest.approx(math.log(0.1 / 0.95))
    assert delta[2] == pytest.approx(math.log(0.7 / 0.8))
    life.record_scan(np.array([True]), [], np.array([9.0]), 5.0)  # outside the profile
    assert life.log_odds[0] == pytest.approx(before[0] + delta[0])


def test_log_odds_stay_within_max_log_odds() -> None:
    life = _life(1)
    _looks(life, [1.0], [0], 50)
    assert life.log_odds[0] == pytest.approx(life.config.landmarks.max_log_odds)


def test_a_rod_missed_between_two_beams_for_many_scans_stays() -> None:
    """At 6 m the laser finds the rod in 1 of 4 scans (Pd 0.3 there): 400 looks of that
    kind never retire it, while the same misses close by would have within a few looks."""
    life = _life(1)
    for _ in range(100):
        _looks(life, [6.0], [], 3)
        _looks(life, [6.0], [0], 1)
        assert life.failing(1) == []
    assert life.log_odds[0] > life.config.landmarks.confirm_log_odds
    near = _life(1)
    _looks(near, [1.0], [], 4)
    assert near.failing(1) == [0]


def test_a_walker_that_stood_and_left_is_retired_within_the_bound() -> None:
    """Legs mapped while the person stood 1.5 m away (seen in every scan for 60 s), then
    gone: retired after (max_log_odds - retire_log_odds) / |miss evidence| looks."""
    life = _life(1)
    _looks(life, [1.5], [0], 600)
    bound = life.evidence.looks_to_retire(1.5)
    assert bound == pytest.approx((12.0 + 4.6) / -math.log(0.01 / 0.99))
    k = 0
    while not life.failing(1):
        _looks(life, [1.5], [], 1, t0=60.0 + 0.1 * k)
        k += 1
    assert k == math.ceil(bound)


def test_a_landmark_behind_an_occluder_is_not_penalised() -> None:
    """The rod at 5 m behind a nearer one (same bearing) is not predicted visible: its
    misses meanwhile are no looks, its existence unchanged."""
    zhat = np.array([[2.0, 0.1], [5.0, 0.1]])
    vis = predicted_visible(zhat, 8.0, 1.5, 0.05)
    assert vis.tolist() == [True, False]
    life = _life(2)
    before = life.log_odds[1]
    for s in range(200):
        life.record_scan(vis, [0], zhat[:, 0], 0.1 * (s + 1))
    assert life.log_odds[1] == before and life.failing(2) == []


def test_looks_closer_than_the_look_interval_count_as_a_fraction() -> None:
    life = _life(1, look_interval_s=0.2)
    life.log_odds[0] = 0.0
    life.last_look_s[0] = 0.0
    _looks(life, [1.0], [0], 5, dt=0.04)  # 5 scans at 25 Hz: one full look
    assert life.log_odds[0] == pytest.approx(math.log(0.99 / 0.01))


def test_a_retired_place_gives_its_evidence_to_a_new_candidate_there() -> None:
    life = _life(2)
    life.log_odds[1] = -4.6
    assert life.failing(2) == [1]
    life.remember([1], np.array([[4.0, 1.0]]))
    assert life.place_log_odds(np.array([4.05, 1.0])) == pytest.approx((-4.6, 0.0))
    assert life.place_log_odds(np.array([6.0, 1.0])) == (0.0, 0.0)
    t, _ = life.tentatives.sight(np.array([4.05, 1.0]), 1.0,
                                 prior_log_odds=life.place_log_odds(np.array([4.05, 1.0]))[0])
    assert life.tentatives.log_odds[t] == pytest.approx(-4.6)


def test_a_candidate_is_confirmed_by_looks_and_dropped_when_missed() -> None:
    life = _life(0)
    laser = np.array([0.0, 0.0, 0.0])
    t, _ = life.tentatives.sight(np.array([1.0, 0.0]), 0.0)  # creation: prior 0, no look
    assert not life.confirmed(t)
    life.tentatives.sight(np.array([1.0, 0.0]), 0.1)
    life.look_at_tentatives(laser, {t}, 0.1, 1.5)
    assert life.tentatives.log_odds[t] == pytest.approx(math.log(99.0))
    assert not life.confirmed(t)  # log(99) = 4.595 < confirm_log_odds 4.6
    life.tentatives.sight(np.array([1.0, 0.0]), 0.15)
    life.look_at_tentatives(laser, {t}, 0.15, 1.5)
    assert life.confirmed(t)
    u, _ = life.tentatives.sight(np.array([0.0, 1.5]), 0.2)  # in view (|bearing| 1.57 > 1.5)
    life.look_at_tentatives(laser, set(), 0.3, 1.5)
    assert life.tentatives.log_odds[u] == 0.0  # out of the field of view: no look
    life.look_at_tentatives(np.array([0.0, 0.0, 1.0]), set(), 0.4, 1.5)
    assert life.tentatives.log_odds[u] == pytest.approx(math.log(0.01 / 0.99))
    assert life.retire_tentatives(0.4) == 0
    life.tentatives.log_odds[u] = -4.7
    assert life.retire_tentatives(0.4) == 1 and len(life.tentatives) == 1
    assert life.places.tolist() == [[0.0, 1.5, -4.6, 0.0]]  # a retired candidate's place


def test_confirmation_also_needs_the_span_and_a_static_fit() -> None:
    life = _life(0, landmarks__tentative_min_span_s=1.0, landmarks__tentative_max_speed_m_s=0.05)
    t, _ = life.tentatives.sight(np.array([2.0, 0.0]), 0.0)
    for k in range(1, 6):  # moving at 0.2 m/s
        life.tentatives.sight(np.array([2.0, 0.2 * 0.3 * k]), 0.3 * k)
    life.tentatives.log_odds[t] = 10.0
    assert not life.confirmed(t)
    s, _ = life.tentatives.sight(np.array([5.0, 0.0]), 0.0)
    life.tentatives.sight(np.array([5.0, 0.0]), 0.5)
    life.tentatives.log_odds[s] = 10.0
    assert not life.confirmed(s)  # 0.5 s < 1 s span
    life.tentatives.sight(np.array([5.0, 0.0]), 1.2)
    assert life.confirmed(s)


def test_fusing_keeps_the_stronger_evidence_and_deleting_compacts_the_slots() -> None:
    life = _life(3)
    life.log_odds[:3] = (1.0, 7.0, 3.0)
    life.matched[:3] = (4, 2, 1)
    life.absorb(0, 1)
    assert life.log_odds[0] == 7.0 and life.matched[0] == 6
    life.kept(np.array([0, 2]), 3)
    assert life.log_odds[:3].tolist() == [7.0, 3.0, 0.0]
    assert life.matched[:3].tolist() == [6, 1, 0] and math.isnan(life.last_look_s[2])
    c = life.counters(np.array([1]))
    life.set_counters(np.array([2]), c)
    assert life.counters(np.array([2]))[1].tolist() == c[1].tolist()


def test_growing_keeps_the_records_and_clearing_forgets_everything() -> None:
    life = _life(2)
    _looks(life, [1.0, 3.0], [0], 3)
    life.remember([1], np.array([[0.0, 0.0]]))
    kept = life.log_odds[:2].copy()
    life.grow(32, 2)
    assert life.log_odds.size == 32 and life.log_odds[:2].tolist() == kept.tolist()
    assert np.isnan(life.last_look_s[2:]).all()
    life.clear()
    assert not life.matched.any() and life.places.shape == (0, 4) and len(life.tentatives) == 0


@pytest.mark.parametrize(("kw", "name"), [
    (dict(range_edges_m=(1.0,)), "range_edges_m"),
    (dict(range_edges_m=(1.0, 0.5)), "range_edges_m"),
    (dict(detection_probability=(0.9,)), "detection_probability"),
    (dict(false_probability=(0.1, 0.1)), "false_probability"),
    (dict(confirm_log_odds=-5.0), "confirm_log_odds"),
    (dict(retire_log_odds=-20.0), "retire_log_odds"),
])
def test_a_bad_profile_names_the_parameter(kw: dict[str, object], name: str) -> None:
    with pytest.raises(ConfigError, match=name):
        LandmarksConfig(**kw)  # type: ignore[arg-type]


def test_the_profile_bins_and_detection_probability() -> None:
    m = EvidenceModel(LandmarksConfig(**PROFILE))  # type: ignore[arg-type]
    assert m.bins([0.1, 0.2, 1.99, 2.0, 8.0, 8.01]).tolist() == [-1, 0, 0, 1, 2, -1]
    assert m.detection_probability([1.0, 3.0, 9.0]).tolist() == [0.99, 0.9, 0.0]


# --- landmark versus clutter (landmarks.clutter_probability) ----------------------------------
#: the hard hall's kind: far off a post is detected as often as a rod, near it is resolved
CLUTTER = dict(range_edges_m=(0.2, 2.5, 8.0), detection_probability=(0.98, 0.5),
               false_probability=(0.001, 0.001), clutter_probability=(0.2, 0.8))


def _clutter_life(n: int) -> LandmarkLife:
    ev = LandmarksConfig(**CLUTTER, look_interval_s=0.0)  # type: ignore[arg-type]
    life = LandmarkLife(SlamConfig(landmarks=ev), 8)
    for i in range(n):
        life.added(i, ev.confirm_log_odds, 0.0)
    return life


def test_far_looks_say_nothing_of_clutter_and_near_misses_retire_it() -> None:
    """Landmark versus clutter: a far match gains nothing (Pd 0.5 < Pc 0.8: clipped at 0), a
    far miss loses nothing (log(0.5/0.2) > 0: clipped); within 2.5 m a match gains
    log(0.98/0.2) = 1.59 and a miss costs log(0.02/0.8) = -3.69. A post matched from afar
    for 100 looks is retired after 2 near misses (0 - 2 * 3.69 <= -4.6); a rod matched near
    stays, and existence alone would have kept the post (its far matches raised it)."""
    life = _clutter_life(2)
    _looks(life, [5.0, 5.0], [0, 1], 100)
    assert life.clutter_log_odds[:2].tolist() == [0.0, 0.0]
    assert life.log_odds[:2].tolist() == pytest.approx([12.0, 12.0])
    _looks(life, [5.0, 5.0], [], 3)
    assert life.clutter_log_odds[:2].tolist() == [0.0, 0.0]
    _looks(life, [1.5, 1.5], [1], 1, t0=20.0)  # 0 missed near, 1 matched
    assert life.clutter_log_odds[0] == pytest.approx(math.log(0.02 / 0.8))
    assert life.clutter_log_odds[1] == pytest.approx(math.log(0.98 / 0.2))
    assert life.failing(2) == []
    _looks(life, [1.5, 1.5], [1], 1, t0=30.0)
    assert life.failing(2) == [0] and life.log_odds[0] > 0.0


def test_a_place_retired_as_clutter_is_not_mapped_again_from_afar() -> None:
    life = _clutter_life(1)
    _looks(life, [1.5], [], 2)
    life.remember([0], np.array([[4.0, 1.0]]))
    prior, prior_c = life.place_log_odds(np.array([4.05, 1.0]))
    assert prior_c == pytest.approx(-4.6) and prior <= 0.0
    t, _ = life.tentatives.sight(np.array([4.05, 1.0]), 0.0, prior_log_odds=prior,
                                 prior_clutter_log_odds=prior_c)
    for k in range(1, 20):  # seen from 5 m at every scan: existence confirmed, still clutter
        life.tentatives.sight(np.array([4.05, 1.0]), 0.1 * k)
        life.look_at_tentatives(np.array([-1.0, 1.0, 0.0]), {t}, 0.1 * k, 1.5)
    assert life.tentatives.log_odds[t] >= life.config.landmarks.confirm_log_odds
    assert not life.confirmed(t)


def test_no_clutter_profile_means_no_clutter_channel() -> None:
    ev = LandmarksConfig(range_edges_m=(0.2, 4.0), detection_probability=(0.9,),
                        false_probability=(0.01,), clutter_probability=(0.0, 0.0, 0.0, 0.0))
    assert ev.clutter_probability == (0.0,)  # the all-zero default fits any bins
    with pytest.raises(ConfigError, match="clutter_probability"):
        LandmarksConfig(range_edges_m=(0.2, 4.0), detection_probability=(0.9,),
                       false_probability=(0.01,), clutter_probability=(0.5, 0.5))
