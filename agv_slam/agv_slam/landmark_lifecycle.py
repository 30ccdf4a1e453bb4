"""The life of a mapped landmark: the per-landmark visibility records, the places of deleted
landmarks, the candidates waiting to be mapped, and the rules that decide from them.

Pure numpy; :class:`agv_slam.ekf.EkfSlam` owns one :class:`LandmarkLife` and calls it once
per scan (:meth:`LandmarkLife.record_scan`), when the state changes (a landmark added,
marginalized, fused; the state grown) and to decide deletions (:meth:`LandmarkLife.failing`)
and whether a candidate may enter the map (:meth:`LandmarkLife.refused_place`,
:meth:`LandmarkLife.tentative_static`). The compressed EKF moves records between its filters
with :meth:`LandmarkLife.counters` / :meth:`LandmarkLife.set_counters`.

The rules (parameters in ``docs/parameters.md``): a landmark predicted visible (in range, in
the field of view, not occluded) in at least ``landmark_min_visible`` scans is deleted if it
was matched in fewer than ``landmark_min_match_ratio`` of them, or missed
``landmark_max_missed`` times in a row, or — within ``landmark_near_range_m`` of the laser —
matched in fewer than ``landmark_min_near_match_ratio`` of those scans (clutter the
detector took for a rod from afar). Design notes: ``docs/design.md`` (## Association and map).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from agv_slam.association import TentativeLandmarks
from agv_slam.slam_config import SlamConfig

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
#: One landmark's records, in :attr:`LandmarkLife.COUNTERS` order.
Counters = tuple[IntArray, ...]


class LandmarkLife:
    """Visibility records (one slot per landmark of the state), remembered places, tentatives."""

    #: Per landmark: scans predicted visible, matched, consecutive visible misses; the first
    #: two within ``landmark_near_range_m``, and the stamp of the first scan within it [ns]
    #: (0: none yet; a stamp of 0 is kept as 1 ns).
    COUNTERS = ("visible", "matched", "missed", "near_visible", "near_matched", "near_first_ns")

    def __init__(self, config: SlamConfig, capacity: int) -> None:
        self.config = config
        self.visible = np.zeros(capacity, dtype=np.int64)
        self.matched = np.zeros(capacity, dtype=np.int64)
        self.missed = np.zeros(capacity, dtype=np.int64)
        self.near_visible = np.zeros(capacity, dtype=np.int64)
        self.near_matched = np.zeros(capacity, dtype=np.int64)
        self.near_first_ns = np.zeros(capacity, dtype=np.int64)
        self.tentatives = TentativeLandmarks(config.tentative_radius_m)
        #: (k, 3) places of deleted landmarks, with the near rule on: x, y [m] and the range
        #: [m] a new landmark there must be seen from closer than (0: never mapped again,
        #: clutter; else the range from the laser at which it was deleted)
        self.places = np.zeros((0, 3))

    def set_config(self, config: SlamConfig) -> None:
        self.config = config
        self.tentatives.radius_m = config.tentative_radius_m

    # --- slots ---------------------------------------------------------------------------
    def _arrays(self) -> Counters:
        return tuple(getattr(self, name) for name in self.COUNTERS)

    def counters(self, ids: npt.ArrayLike) -> Counters:
        """Copies of the records of landmarks ``ids``."""
        idx = np.asarray(ids, dtype=np.intp)
        return tuple(a[idx].copy() for a in self._arrays())

    def set_counters(self, ids: npt.ArrayLike, counters: Counters) -> None:
        """Write ``counters`` (as :meth:`counters` gives them) into the slots ``ids``."""
        idx = np.asarray(ids, dtype=np.intp)
        for arr, src in zip(self._arrays(), counters, strict=True):
            arr[idx] = src

    def clear(self) -> None:
        """No records, no places, no tentatives (an empty map)."""
        for arr in self._arrays():
            arr[:] = 0
        self.places = np.zeros((0, 3))
        self.tentatives.clear()

    def grow(self, capacity: int, n: int) -> None:
        """Slots for ``capacity`` landmarks, the first ``n`` kept."""
        for name in self.COUNTERS:
            grown = np.zeros(capacity, dtype=np.int64)
            grown[:n] = getattr(self, name)[:n]
            setattr(self, name, grown)

    def added(self, index: int) -> None:
        """A landmark entered slot ``index``, seen (and matched) in the scan that adds it."""
        self.visible[index] = self.matched[index] = 1
        self.missed[index] = self.near_visible[index] = self.near_matched[index] = 0
        self.near_first_ns[index] = 0

    def kept(self, keep: npt.NDArray[np.intp], n: int) -> None:
        """Of the first ``n`` slots only ``keep`` (sorted) stay, moved to the front."""
        for arr in self._arrays():
            arr[: keep.size] = arr[keep]
            arr[keep.size: n] = 0

    def absorb(self, keep: int, drop: int) -> None:
        """Landmark ``drop`` is fused into ``keep``: ``keep``'s record takes ``drop``'s."""
        v = max(self.visible[keep], self.visible[drop])
        self.matched[keep] = min(v, self.matched[keep] + self.matched[drop])
        self.visible[keep] = v
        self.missed[keep] = min(self.missed[keep], self.missed[drop])
        nv = max(self.near_visible[keep], self.near_visible[drop])
        self.near_matched[keep] = min(nv, self.near_matched[keep] + self.near_matched[drop])
        self.near_visible[keep] = nv
        firsts = [int(f) for f in (self.near_first_ns[keep], self.near_first_ns[drop]) if f]
        self.near_first_ns[keep] = min(firsts) if firsts else 0

    # --- one scan --------------------------------------------------------------------------
    def record_scan(self, visible: npt.NDArray[np.bool_], matched: list[int], stamp_ns: int,
                    near: npt.NDArray[np.bool_] | None = None) -> bool:
        """Count one scan in the records of the ``visible.size`` landmarks (matched counts as
        visible; ``near``: predicted within ``landmark_near_range_m``); True if a landmark
        predicted visible was not matched (only then can one fail)."""
        n = visible.size
        vis = visible.copy()
        vis[matched] = True
        self.visible[:n] += vis
        self.matched[matched] += 1
        self.missed[:n] += vis
        self.missed[matched] = 0
        if near is not None:
            near_vis = near & vis
            self.near_visible[:n] += near_vis
            self.near_matched[matched] += near_vis[matched]
            first = self.near_first_ns[:n]
            first[near_vis & (first == 0)] = max(stamp_ns, 1)
        return int(np.count_nonzero(vis)) > len(matched)

    def established(self, n: int) -> npt.NDArray[np.bool_]:
        """Landmarks matched in at least ``match_established_min`` scans."""
        return self.matched[:n] >= self.config.match_established_min

    def near_suspects(self, near: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
        """Of the landmarks predicted ``near``, those matched there in fewer than the near
        match ratio so far (what the near rule is judging)."""
        n = near.size
        return near & (self.near_matched[:n]
                       < self.config.landmark_min_near_match_ratio * self.near_visible[:n])

    def near_failing(self, n: int, stamp_ns: int, min_visible: int | None = None
                     ) -> npt.NDArray[np.bool_]:
        """Per landmark: fails ``landmark_min_near_match_ratio`` (seen close, rarely matched)
        once predicted visible that close in ``min_visible`` scans (default
        ``landmark_min_visible``, and then also ``landmark_near_min_span_s`` after the first
        of them)."""
        c = self.config
        nv = self.near_visible[:n]
        if c.landmark_min_near_match_ratio <= 0.0:
            return np.zeros(n, dtype=bool)
        judged = nv >= (c.landmark_min_visible if min_visible is None else min_visible)
        if min_visible is None and c.landmark_near_min_span_s > 0.0:
            first = self.near_first_ns[:n]
            judged &= (first > 0) & (stamp_ns - first >= round(c.landmark_near_min_span_s * 1e9))
        return judged & (self.near_matched[:n] < c.landmark_min_near_match_ratio * nv)

    def failing(self, n: int, stamp_ns: int) -> list[int]:
        """Landmarks whose visibility record fails (see the module docstring): ghosts,
        outlier-born landmarks, objects that moved, clutter taken for a rod from afar."""
        c = self.config
        vis, hit, miss = self.visible[:n], self.matched[:n], self.missed[:n]
        bad = (vis >= c.landmark_min_visible) & (hit < c.landmark_min_match_ratio * vis)
        if c.landmark_max_missed > 0:
            bad |= miss >= c.landmark_max_missed
        bad |= self.near_failing(n, stamp_ns)
        return np.flatnonzero(bad).tolist()

    # --- places of deleted landmarks -------------------------------------------------------------
    def remember(self, deleted: list[int], points: FloatArray, ranges_m: FloatArray, n: int,
                 stamp_ns: int) -> None:
        """Keep where the landmarks ``deleted`` (at map ``points``, ``ranges_m`` from the
        laser) were, with the near rule on. Near evidence below the near match ratio
        (whichever rule deletes them) marks clutter: no new landmark within
        ``tentative_radius_m`` of it. Any other deletion marks a suspect place: a new
        landmark there must be seen from closer than the laser was at the deletion. At most
        ``max_landmarks`` places, the oldest forgotten first."""
        c = self.config
        if not deleted or c.landmark_near_range_m <= 0.0 or c.landmark_min_near_match_ratio <= 0.0:
            return
        bad = self.near_failing(n, stamp_ns, min_visible=1)
        idx = np.asarray(deleted, dtype=np.intp)
        closer_than = np.where(bad[idx], 0.0, ranges_m)
        self.places = np.vstack((self.places, np.column_stack((points, closer_than))))[
            -c.max_landmarks:]

    def refused_place(self, point: FloatArray, range_m: float) -> bool:
        """A new candidate at ``point`` seen from ``range_m`` is not mapped: within
        ``tentative_radius_m`` of a place it is not seen closer to than required."""
        mem = self.places
        if not mem.shape[0]:
            return False
        close = np.hypot(mem[:, 0] - point[0], mem[:, 1] - point[1]) < self.config.tentative_radius_m
        return bool(np.any(close & (range_m >= mem[:, 2])))

    # --- candidates ------------------------------------------------------------------------
    def tentative_static(self, index: int) -> bool:
        """A tentative seen over ``tentative_min_span_s`` whose sightings do not drift faster
        than ``tentative_max_speed_m_s`` (a moving object's do)."""
        c = self.config
        if c.tentative_min_span_s <= 0.0 and c.tentative_max_speed_m_s <= 0.0:
            return True
        span, speed = self.tentatives.span_and_speed(index)
        return span >= c.tentative_min_span_s and (
            c.tentative_max_speed_m_s <= 0.0 or speed <= c.tentative_max_speed_m_s)
