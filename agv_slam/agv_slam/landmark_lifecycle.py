"""The life of a mapped landmark: its existence evidence, the places of retired landmarks and
the candidates waiting to be mapped.

Pure numpy; :class:`agv_slam.ekf.EkfSlam` owns one :class:`LandmarkLife` and calls it once
per scan (:meth:`LandmarkLife.record_scan`, :meth:`LandmarkLife.look_at_tentatives`), when
the state changes (a landmark added, marginalized, fused; the state grown) and to decide
retirements (:meth:`LandmarkLife.failing`) and whether a candidate enters the map
(:meth:`LandmarkLife.confirmed`). The compressed EKF moves records between its filters with
:meth:`LandmarkLife.counters` / :meth:`LandmarkLife.set_counters`.

Existence is one evidence model (:mod:`agv_slam.landmark_evidence`): a log-odds per landmark
and per candidate, raised by each look that matched it and lowered by each look that
missed it, as much as the sensor's detection profile says a match or a miss means at that
range. A candidate also needs sightings spanning ``tentative_min_span_s`` that fit one
point (their least-squares line slower than ``tentative_max_speed_m_s``): a moving object's
sightings drift. Design notes: ``docs/design.md`` (## Association and map).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from agv_slam.landmark_evidence import EvidenceModel
from agv_slam.slam_config import SlamConfig

FloatArray = npt.NDArray[np.float64]
#: One landmark's records, in :attr:`LandmarkLife.COUNTERS` order.
Counters = tuple[npt.NDArray[np.generic], ...]


@dataclass
class TentativeLandmarks:
    """Candidate landmarks (map points) waiting for enough sightings to enter the state.

    Each keeps its sightings' running mean, count, first and last time, and the sums of
    a least-squares line p(t) = a + v·t through them: :meth:`span_and_speed` gives the
    time span and the fitted speed |v| (a moving object's sightings drift).
    """

    radius_m: float
    points: list[FloatArray] = field(default_factory=list)
    counts: list[int] = field(default_factory=list)
    last_seen_s: list[float] = field(default_factory=list)
    first_seen_s: list[float] = field(default_factory=list)
    #: per tentative: Σt, Σt², Σp (2), Σt·p (2) with t from its first sighting
    sums: list[FloatArray] = field(default_factory=list)
    #: per tentative: existence log-odds and the time of its last look [s]
    #: (:mod:`agv_slam.landmark_evidence`)
    log_odds: list[float] = field(default_factory=list)
    clutter_log_odds: list[float] = field(default_factory=list)
    last_look_s: list[float] = field(default_factory=list)

    def _lists(self) -> tuple[list, ...]:  # type: ignore[type-arg]
        return (self.points, self.counts, self.last_seen_s, self.first_seen_s, self.sums,
                self.log_odds, self.clutter_log_odds, self.last_look_s)

    def __len__(self) -> int:
        return len(self.points)

    def clear(self) -> None:
        for lst in self._lists():
            lst.clear()

    def span_s(self, index: int) -> float:
        """Time from the first to the last sighting of a tentative [s]."""
        return self.last_seen_s[index] - self.first_seen_s[index]

    def sight(self, point: FloatArray, stamp_s: float, exclude: set[int] | None = None,
              prior_log_odds: float = 0.0, prior_clutter_log_odds: float = 0.0
              ) -> tuple[int, int]:
        """Record a sighting at map ``point``; returns (tentative index, its sighting count).

        The nearest tentative within ``radius_m`` (not in ``exclude``, e.g. already sighted
        in this scan) absorbs it (running mean); otherwise a new tentative starts, with
        existence log-odds ``prior_log_odds`` (landmark versus clutter
        ``prior_clutter_log_odds``) and its first look at ``stamp_s``.
        """
        best, best_d = -1, self.radius_m
        for k, p in enumerate(self.points):
            if exclude and k in exclude:
                continue
            dist = float(np.hypot(*(p - point)))
            if dist <= best_d:
                best, best_d = k, dist
        px, py = float(point[0]), float(point[1])
        if best < 0:
            self.points.append(np.asarray(point, dtype=float).copy())
            self.counts.append(1)
            self.last_seen_s.append(stamp_s)
            self.first_seen_s.append(stamp_s)
            self.sums.append(np.array((0.0, 0.0, px, py, 0.0, 0.0)))
            self.log_odds.append(prior_log_odds)
            self.clutter_log_odds.append(prior_clutter_log_odds)
            self.last_look_s.append(stamp_s)
            return len(self.points) - 1, 1
        n = self.counts[best] + 1
        self.points[best] = self.points[best] + (point - self.points[best]) / n
        self.counts[best] = n
        self.last_seen_s[best] = stamp_s
        t = stamp_s - self.first_seen_s[best]
        self.sums[best] += (t, t * t, px, py, t * px, t * py)
        return best, n

    def span_and_speed(self, index: int) -> tuple[float, float]:
        """Time from the first to the last sighting [s] and the speed of the least-squares
        line through the sightings [m/s] (0 while the span is 0)."""
        n = self.counts[index]
        st, stt, sx, sy, stx, sty = self.sums[index].tolist()
        span = self.last_seen_s[index] - self.first_seen_s[index]
        var_t = stt - st * st / n
        if n < 2 or not var_t > 1e-12:
            return span, 0.0
        vx = (stx - st * sx / n) / var_t
        vy = (sty - st * sy / n) / var_t
        return span, math.hypot(vx, vy)

    def remove(self, index: int) -> None:
        for lst in self._lists():
            del lst[index]

    def expire(self, stamp_s: float, timeout_s: float) -> int:
        """Drop tentatives not seen for more than ``timeout_s``; returns how many."""
        keep = [k for k, t in enumerate(self.last_seen_s) if stamp_s - t <= timeout_s]
        dropped = len(self.points) - len(keep)
        if dropped:
            self.keep(keep)
        return dropped

    def keep(self, keep: list[int]) -> None:
        """Only the tentatives ``keep`` (in that order) stay."""
        for lst in self._lists():
            lst[:] = [lst[k] for k in keep]


class LandmarkLife:
    """Existence records (one slot per landmark of the state), retired places, candidates."""

    #: Per landmark: scans it was matched in, its existence log-odds, the time of its last
    #: look [s] (NaN: none).
    COUNTERS = ("matched", "log_odds", "clutter_log_odds", "last_look_s")
    _FILL = {"matched": 0, "log_odds": 0.0, "clutter_log_odds": 0.0, "last_look_s": math.nan}

    def __init__(self, config: SlamConfig, capacity: int) -> None:
        self.config = config
        self.evidence = EvidenceModel(config.landmarks)
        self.matched = np.zeros(capacity, dtype=np.int64)
        self.log_odds = np.zeros(capacity)
        #: landmark versus clutter (``landmarks.clutter_probability``; 0 where none is known)
        self.clutter_log_odds = np.zeros(capacity)
        self.last_look_s = np.full(capacity, math.nan)
        self.tentatives = TentativeLandmarks(config.landmarks.tentative_radius_m)
        #: (k, 4) places of retired landmarks and candidates: x, y [m] and the existence and
        #: landmark-versus-clutter log-odds a new candidate within ``tentative_radius_m``
        #: starts from
        self.places = np.zeros((0, 4))

    def set_config(self, config: SlamConfig) -> None:
        self.config = config
        self.evidence = EvidenceModel(config.landmarks)
        self.tentatives.radius_m = config.landmarks.tentative_radius_m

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
        """No records, no places, no candidates (an empty map)."""
        for name in self.COUNTERS:
            getattr(self, name)[:] = self._FILL[name]
        self.places = np.zeros((0, 4))
        self.tentatives.clear()

    def grow(self, capacity: int, n: int) -> None:
        """Slots for ``capacity`` landmarks, the first ``n`` kept."""
        for name in self.COUNTERS:
            old = getattr(self, name)
            grown = np.full(capacity, self._FILL[name], dtype=old.dtype)
            grown[:n] = old[:n]
            setattr(self, name, grown)

    def added(self, index: int, log_odds: float, stamp_s: float,
              clutter_log_odds: float = 0.0) -> None:
        """A landmark entered slot ``index`` with existence ``log_odds`` (and
        ``clutter_log_odds``), matched (and looked at) in the scan of ``stamp_s`` that adds
        it."""
        self.matched[index] = 1
        self.log_odds[index] = log_odds
        self.clutter_log_odds[index] = clutter_log_odds
        self.last_look_s[index] = stamp_s

    def kept(self, keep: npt.NDArray[np.intp], n: int) -> None:
        """Of the first ``n`` slots only ``keep`` (sorted) stay, moved to the front."""
        for name in self.COUNTERS:
            arr = getattr(self, name)
            arr[: keep.size] = arr[keep]
            arr[keep.size: n] = self._FILL[name]

    def absorb(self, keep: int, drop: int) -> None:
        """Landmark ``drop`` is fused into ``keep``: ``keep`` takes the stronger evidence."""
        self.matched[keep] += self.matched[drop]
        self.log_odds[keep] = max(self.log_odds[keep], self.log_odds[drop])
        self.clutter_log_odds[keep] = max(self.clutter_log_odds[keep],
                                          self.clutter_log_odds[drop])
        looks = [t for t in (self.last_look_s[keep], self.last_look_s[drop]) if math.isfinite(t)]
        self.last_look_s[keep] = max(looks) if looks else math.nan

    # --- one scan --------------------------------------------------------------------------
    def record_scan(self, visible: npt.NDArray[np.bool_], matched: list[int],
                    ranges_m: FloatArray, stamp_s: float) -> bool:
        """One look at each of the ``visible.size`` landmarks predicted visible (in the field
        of view and the profile's ranges, not occluded; ``ranges_m`` predicted) or matched;
        True if one predicted visible was not matched (only then can one fail)."""
        n = visible.size
        vis = visible.copy()
        vis[matched] = True
        self.matched[matched] += 1
        idx = np.flatnonzero(vis)
        hit = np.zeros(n, dtype=bool)
        hit[matched] = True
        self.evidence.look(self.log_odds, self.last_look_s, idx, ranges_m[idx], hit[idx],
                           stamp_s, self.clutter_log_odds)
        return int(idx.size) > len(matched)

    def established(self, n: int) -> npt.NDArray[np.bool_]:
        """Landmarks matched in at least ``match_established_min`` scans."""
        return self.matched[:n] >= self.config.consistency.match_established_min

    def established_looks(self, visible: npt.NDArray[np.bool_], updated: list[int],
                          ranges_m: FloatArray) -> tuple[int, int, float]:
        """What one scan says of the established landmarks (call it before
        :meth:`record_scan` counts the scan): how many it predicted visible (``visible``, a
        mask over every landmark; the matched ones, ``updated``, counted in), how many of
        them matched, and their map evidence (:meth:`EvidenceModel.seen_evidence` at the
        predicted ``ranges_m``)."""
        established = self.established(visible.size)
        seen = visible.copy()
        seen[updated] = True
        seen &= established
        matched = int(np.count_nonzero(established[updated])) if updated else 0
        return (int(np.count_nonzero(seen)), matched,
                self.evidence.seen_evidence(ranges_m, seen, updated))

    def failing(self, n: int) -> list[int]:
        """Landmarks whose existence log-odds fell to ``landmarks.retire_log_odds`` (ghosts,
        outlier-born landmarks, objects that left) or whose landmark-versus-clutter log-odds
        did (clutter that the near looks unmask)."""
        retire = self.config.landmarks.retire_log_odds
        bad = (self.log_odds[:n] <= retire) | (self.clutter_log_odds[:n] <= retire)
        return np.flatnonzero(bad).tolist()

    # --- places of retired landmarks -------------------------------------------------------
    def remember(self, deleted: list[int], points: FloatArray) -> None:
        """Keep where the landmarks ``deleted`` (at map ``points``) were, with the retirement
        threshold as their evidence (a candidate there starts from it: it needs the looks
        from there to the confirmation threshold); at most ``max_landmarks`` places, the
        oldest forgotten first."""
        if not deleted:
            return
        idx = np.asarray(deleted, dtype=np.intp)
        retire = self.config.landmarks.retire_log_odds
        lo = np.clip(self.log_odds[idx], retire, 0.0)
        lc = np.clip(self.clutter_log_odds[idx], retire, 0.0)
        rows = np.column_stack((points, lo, lc))
        self.places = np.vstack((self.places, rows))[-self.config.landmarks.max_count:]

    def place_log_odds(self, point: FloatArray) -> tuple[float, float]:
        """Existence and landmark-versus-clutter log-odds a new candidate at ``point`` starts
        from: the lowest of the retired places within ``tentative_radius_m`` (0: none)."""
        mem = self.places
        if not mem.shape[0]:
            return 0.0, 0.0
        close = np.hypot(mem[:, 0] - point[0], mem[:, 1] - point[1]) < self.config.landmarks.tentative_radius_m
        if not close.any():
            return 0.0, 0.0
        return float(np.min(mem[close, 2])), float(np.min(mem[close, 3]))

    # --- candidates ------------------------------------------------------------------------
    def sight_candidates(self, points: FloatArray, map_xy: FloatArray, stamp_s: float
                         ) -> tuple[dict[int, int], int]:
        """Feed the unpaired detections at map ``points`` (k, 2) to the candidate list: one
        nearer than ``min_separation_m`` to a landmark of ``map_xy`` (n, 2) is ambiguous and
        skipped; each other one sights a candidate not yet sighted in this scan (a new one
        starts from :meth:`place_log_odds`). Returns {candidate: row of ``points``} in
        sighting order and the ambiguous count."""
        sighted: dict[int, int] = {}
        ambiguous = 0
        sep = self.config.landmarks.min_separation_m
        for k in range(points.shape[0]):
            if map_xy.shape[0] and float(np.min(np.hypot(*(map_xy - points[k]).T))) < sep:
                ambiguous += 1
                continue
            prior, prior_c = self.place_log_odds(points[k])
            t_idx, _count = self.tentatives.sight(points[k], stamp_s, exclude=set(sighted),
                                                  prior_log_odds=prior,
                                                  prior_clutter_log_odds=prior_c)
            sighted[t_idx] = k
        return sighted, ambiguous

    def look_at_tentatives(self, laser_pose: FloatArray, sighted: set[int], stamp_s: float,
                           half_fov_rad: float) -> None:
        """One look at each candidate in the field of view and the profile's ranges from
        ``laser_pose`` (x, y, yaw in map): a match if sighted in this scan (``sighted``;
        those created in it excepted: their first look is their creation)."""
        t = self.tentatives
        if not len(t):
            return
        pts = np.asarray(t.points)
        dx, dy = pts[:, 0] - laser_pose[0], pts[:, 1] - laser_pose[1]
        rng = np.hypot(dx, dy)
        brg = np.remainder(np.arctan2(dy, dx) - laser_pose[2] + math.pi, 2.0 * math.pi) - math.pi
        last = np.asarray(t.last_look_s, dtype=float)
        hit = np.zeros(len(t), dtype=bool)
        hit[list(sighted)] = True
        look = (np.abs(brg) <= half_fov_rad) & (last < stamp_s)
        look |= hit & (last < stamp_s)
        idx = np.flatnonzero(look)
        lo = np.asarray(t.log_odds, dtype=float)
        lc = np.asarray(t.clutter_log_odds, dtype=float)
        self.evidence.look(lo, last, idx, rng[idx], hit[idx], stamp_s, lc)
        t.log_odds[:] = lo.tolist()
        t.clutter_log_odds[:] = lc.tolist()
        t.last_look_s[:] = last.tolist()

    def confirmed(self, index: int) -> bool:
        """A candidate whose existence reached ``landmarks.confirm_log_odds`` (and whose
        landmark-versus-clutter log-odds is above ``retire_log_odds``), seen over
        ``tentative_min_span_s``, whose sightings do not drift faster than
        ``tentative_max_speed_m_s`` (a moving object's do)."""
        c = self.config
        t = self.tentatives
        if (t.log_odds[index] < c.landmarks.confirm_log_odds
                or t.clutter_log_odds[index] <= c.landmarks.retire_log_odds):
            return False
        if c.landmarks.tentative_min_span_s <= 0.0 and c.landmarks.tentative_max_speed_m_s <= 0.0:
            return True
        span, speed = t.span_and_speed(index)
        return span >= c.landmarks.tentative_min_span_s and (
            c.landmarks.tentative_max_speed_m_s <= 0.0 or speed <= c.landmarks.tentative_max_speed_m_s)

    def retire_tentatives(self, stamp_s: float) -> int:
        """Drop the candidates not sighted for ``tentative_timeout_s`` or whose existence
        fell below ``landmarks.retire_log_odds`` (their places remembered as a retired
        landmark's); returns how many."""
        t = self.tentatives
        retire = self.config.landmarks.retire_log_odds
        timeout = self.config.landmarks.tentative_timeout_s
        gone = [k for k in range(len(t)) if t.log_odds[k] < retire]
        if gone:
            rows = np.array([[*t.points[k], retire, min(t.clutter_log_odds[k], 0.0)]
                             for k in gone])
            self.places = np.vstack((self.places, rows))[-self.config.landmarks.max_count:]
        keep = [k for k in range(len(t))
                if stamp_s - t.last_seen_s[k] <= timeout and t.log_odds[k] >= retire]
        dropped = len(t) - len(keep)
        if dropped:
            t.keep(keep)
        return dropped
