"""The landmark records and their rules (agv_slam/landmark_lifecycle.py) on hand-made
sequences of scans."""

from __future__ import annotations

import numpy as np

from agv_slam.landmark_lifecycle import LandmarkLife
from agv_slam.slam_config import SlamConfig

S_NS = 1_000_000_000


def _life(n: int, **cfg: object) -> LandmarkLife:
    life = LandmarkLife(SlamConfig(**cfg), 8)  # type: ignore[arg-type]
    for i in range(n):
        life.added(i)
    return life


def _scans(life: LandmarkLife, n: int, visible: list[bool], matched: list[int], k: int,
           t0: int = 0, near: list[bool] | None = None) -> list[bool]:
    out = []
    for s in range(k):
        out.append(life.record_scan(np.array(visible), list(matched), t0 + s * S_NS // 10,
                                    None if near is None else np.array(near)))
    return out


def test_a_scan_counts_visible_matched_and_consecutive_misses() -> None:
    life = _life(3)
    missed = _scans(life, 3, [True, True, False], [0], 4)
    assert missed == [True] * 4  # landmark 1 was visible and not matched
    assert life.visible[:3].tolist() == [5, 5, 1]  # the scan that added them counts once
    assert life.matched[:3].tolist() == [5, 1, 1] and life.missed[:3].tolist() == [0, 4, 0]
    assert _scans(life, 3, [True, True, False], [0, 1], 1) == [False]
    assert life.missed[1] == 0  # a match ends the run of misses


def test_the_match_ratio_is_judged_only_after_enough_visible_scans() -> None:
    life = _life(2, landmark_min_visible=10, landmark_min_match_ratio=0.5, landmark_max_missed=0)
    _scans(life, 2, [True, True], [0], 8)  # landmark 1: 1 of 9 visible scans matched
    assert life.failing(2, 0) == []
    _scans(life, 2, [True, True], [0], 1)
    assert life.failing(2, 0) == [1]


def test_consecutive_misses_retire_a_landmark_that_was_always_matched_before() -> None:
    life = _life(1, landmark_min_visible=1000, landmark_max_missed=5)
    _scans(life, 1, [True], [0], 50)
    _scans(life, 1, [True], [], 4)
    assert life.failing(1, 0) == []
    _scans(life, 1, [True], [], 1)
    assert life.failing(1, 0) == [0]


def test_the_near_rule_needs_its_span_and_marks_clutter_that_is_never_mapped_again() -> None:
    cfg = dict(landmark_min_visible=5, landmark_min_match_ratio=0.0, landmark_max_missed=0,
               landmark_near_range_m=3.0, landmark_min_near_match_ratio=0.5,
               landmark_near_min_span_s=2.0)
    life = _life(2, **cfg)
    # landmark 1 near and never matched there for 1 s (10 scans at 10 Hz): not yet judged
    _scans(life, 2, [True, True], [0], 10, near=[False, True])
    assert life.failing(2, 9 * S_NS // 10) == []
    _scans(life, 2, [True, True], [0], 15, t0=S_NS, near=[False, True])
    t = S_NS + 14 * S_NS // 10
    assert life.failing(2, t) == [1]
    life.remember([1], np.array([[4.0, 1.0]]), np.array([2.5]), 2, t)
    assert life.places.tolist() == [[4.0, 1.0, 0.0]]  # clutter: refused from any range
    assert life.refused_place(np.array([4.05, 1.0]), 0.5)
    assert not life.refused_place(np.array([6.0, 1.0]), 0.5)


def test_a_landmark_deleted_by_another_rule_is_a_suspect_place_mapped_again_from_closer() -> None:
    life = _life(1, landmark_near_range_m=3.0, landmark_min_near_match_ratio=0.5,
                 landmark_max_missed=3)
    _scans(life, 1, [True], [0], 5, near=[True])
    _scans(life, 1, [True], [], 3, near=[False])
    assert life.failing(1, 0) == [0]
    life.remember([0], np.array([[1.0, 2.0]]), np.array([6.0]), 1, 0)
    assert life.places.tolist() == [[1.0, 2.0, 6.0]]
    assert life.refused_place(np.array([1.0, 2.0]), 7.0)  # seen from as far: refused
    assert not life.refused_place(np.array([1.0, 2.0]), 4.0)  # from closer: allowed


def test_fusing_takes_the_other_record_and_deleting_compacts_the_slots() -> None:
    life = _life(3)
    _scans(life, 3, [True, True, True], [0, 2], 4)
    life.absorb(0, 1)
    assert life.visible[0] == 5 and life.matched[0] == 5 and life.missed[0] == 0
    life.kept(np.array([0, 2]), 3)
    assert life.visible[:3].tolist() == [5, 5, 0] and life.matched[:3].tolist() == [5, 5, 0]
    ids = np.array([1])
    c = life.counters(ids)
    life.set_counters(np.array([2]), c)
    assert life.counters(np.array([2]))[1].tolist() == c[1].tolist()


def test_growing_keeps_the_records_and_clearing_forgets_everything() -> None:
    life = _life(2)
    _scans(life, 2, [True, False], [0], 3)
    life.remember([0], np.array([[0.0, 0.0]]), np.array([1.0]), 2, 0)
    life.grow(32, 2)
    assert life.visible.size == 32 and life.visible[:2].tolist() == [4, 1]
    life.clear()
    assert not life.visible.any() and life.places.shape == (0, 3) and len(life.tentatives) == 0
