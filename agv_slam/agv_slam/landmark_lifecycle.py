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
range. The same looks, weighed by each landmark's own detection rate, are the evidence of the
lost test (:meth:`LandmarkLife.lost_evidence`). A candidate also needs sightings spanning ``tentative_min_span_s`` that fit one
point (their least-squares line slower than ``tentative_max_speed_m_s``): a moving object's
sightings drift. Design notes: ``docs/design.md`` (## Association and map).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from agv_slam.association import TentativeLandmarks
from agv_slam.landmark_evidence import EvidenceModel
from agv_slam.slam_config import SlamConfig

FloatArray = npt.NDArray[np.float64]
#: The lost test (docs/design.md, "Consistency"): the probability that a landmark predicted
#: visible is matched when the pose is wrong (a detection falls in its gate by chance) ...
P_CHANCE_MATCH = 0.1
#: ... the probability that a scan's association fails as a whole on a good pose (its
#: matches no better than chance: JCBB refuses the scan's pairings): 40 times the rate of
#: scans with fewer than half the established landmarks in view matched on 20 synthetic laps
#: (3 in 6,737; agv_slam/test/test_consistency.py) — it bounds what one scan can say ...
SCAN_ASSOCIATION_FAILURE = 0.02
#: ... the looks at the profile's Pd a landmark's own detection rate starts from ...
PRIOR_LOOKS = 2.0
#: ... and the bound of that rate (a landmark matched in every look so far may still be
#: missed: one miss is not proof of a wrong pose).
MAX_DETECTION_RATE = 0.99


def look_weights(last_look_s: FloatArray, stamp_s: float, interval_s: float) -> FloatArray:
    """The weight of a look now at landmarks last looked at ``last_look_s`` [s] (NaN: never):
    a fraction of one within ``interval_s`` of the previous look, as the evidence model
    (``landmarks.look_interval_s``) weighs it."""
    if interval_s <= 0.0:
        return np.ones(np.shape(last_look_s))
    dt = stamp_s - np.asarray(last_look_s, dtype=float)
    return np.where(np.isfinite(dt), np.clip(dt / interval_s, 0.0, 1.0), 1.0)


def scan_lost_evidence(rate: FloatArray, matched: npt.NDArray[np.bool_]) -> float:
    """One scan's log-likelihood ratio, lost against on the map, of its looks at landmarks
    matched at ``rate`` on the map (bounded to [``P_CHANCE_MATCH``, ``MAX_DETECTION_RATE``])
    and with ``P_CHANCE_MATCH`` when lost.

    The scan's association is one decision: on the map the scan is associated (each landmark
    at its rate) or, with ``SCAN_ASSOCIATION_FAILURE`` = q, not (chance matches, as when
    lost): ``-log((1 - q) exp(r) + q)`` with ``r`` the log-likelihood ratio of map against
    chance of its matches and misses; at most ``-log q``.
    """
    p = np.clip(rate, P_CHANCE_MATCH, MAX_DETECTION_RATE)
    r = float(np.sum(np.where(matched, np.log(p / P_CHANCE_MATCH),
                              np.log((1.0 - p) / (1.0 - P_CHANCE_MATCH)))))
    q = SCAN_ASSOCIATION_FAILURE
    if r > 0.0:  # -log((1 - q) e^r + q) without overflow for a well-matched scan
        return -(r + math.log1p(-q) + math.log1p(q / (1.0 - q) * math.exp(-r)))
    return -math.log((1.0 - q) * math.exp(r) + q)


#: One landmark's records, in :attr:`LandmarkLife.COUNTERS` order.
Counters = tuple[npt.NDArray[np.generic], ...]


class LandmarkLife:
    """Existence records (one slot per landmark of the state), retired places, candidates."""

    #: Per landmark: scans it was matched in, its existence log-odds, the time of its last
    #: look [s] (NaN: none), and its looks and matched looks, each weighed as the evidence
    #: weighs it (a fraction of one within ``look_interval_s`` of the previous).
    COUNTERS = ("matched", "log_odds", "clutter_log_odds", "last_look_s", "looks", "hits")
    _FILL = {"matched": 0, "log_odds": 0.0, "clutter_log_odds": 0.0, "last_look_s": math.nan,
             "looks": 0.0, "hits": 0.0}

    def __init__(self, config: SlamConfig, capacity: int) -> None:
        self.config = config
        self.evidence = EvidenceModel(config.landmarks)
        self.matched = np.zeros(capacity, dtype=np.int64)
        self.log_odds = np.zeros(capacity)
        #: landmark versus clutter (``landmarks.clutter_probability``; 0 where none is known)
        self.clutter_log_odds = np.zeros(capacity)
        self.last_look_s = np.full(capacity, math.nan)
        self.looks = np.zeros(capacity)
        self.hits = np.zeros(capacity)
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
        self.looks[index] = self.hits[index] = 1.0

    def kept(self, keep: npt.NDArray[np.intp], n: int) -> None:
        """Of the first ``n`` slots only ``keep`` (sorted) stay, moved to the front."""
        for name in self.COUNTERS:
            arr = getattr(self, name)
            arr[: keep.size] = arr[keep]
            arr[keep.size: n] = self._FILL[name]

    def absorb(self, keep: int, drop: int) -> None:
        """Landmark ``drop`` is fused into ``keep``: ``keep`` takes the stronger evidence."""
        self.matched[keep] += self.matched[drop]
        self.looks[keep] += self.looks[drop]
        self.hits[keep] += self.hits[drop]
        self.log_odds[keep] = max(self.log_odds[keep], self.log_odds[drop])
        self.clutter_log_odds[keep] = max(self.clutter_log_odds[keep],
                                          self.clutter_log_odds[drop])
        looks = [t for t in (self.last_look_s[keep], self.last_look_s[drop]) if math.isfinite(t)]
        self.last_look_s[keep] = max(looks) if looks else math.nan

    # --- one scan --------------------------------------------------------------------------
    def lost_evidence(self, visible: npt.NDArray[np.bool_], matched: list[int],
                      ranges_m: FloatArray, stamp_s: float,
                      established: npt.NDArray[np.bool_]) -> float:
        """The log-likelihood ratio, lost against on the map, of this scan's looks at the
        ``established`` landmarks predicted visible (call before :meth:`record_scan`).

        Each look weighs as in the evidence model; a landmark's detection rate is its own
        (matched looks over looks, from ``PRIOR_LOOKS`` looks at the profile's Pd, at most
        ``MAX_DETECTION_RATE``): a far rod the laser often misses says little by a miss, a
        near one that was always matched says much. On a wrong pose a landmark is matched
        with ``P_CHANCE_MATCH``. Where its rate is no higher the look says nothing.

        The landmarks of one scan are not independent evidence: the scan's association is
        one decision. On the map, a scan is associated (each landmark matched at its rate)
        or, with ``SCAN_ASSOCIATION_FAILURE`` = q, not (matched at chance, as when lost):
        ``llr = -log((1 - q) exp(L_map - L_lost) + q)``, at most ``-log q`` per scan, with
        ``L`` the log-likelihoods of the scan's matches and misses under each rate. The scan
        weighs as its looks do on average (a fast laser's scans are not independent either).
        """
        vis = visible & established
        vis[matched] = established[matched]
        idx = np.flatnonzero(vis)
        if not idx.size:
            return 0.0
        hit = np.zeros(visible.size, dtype=bool)
        hit[matched] = True
        pd = self.evidence.detection_probability(ranges_m[idx])
        rate = (self.hits[idx] + PRIOR_LOOKS * pd) / (self.looks[idx] + PRIOR_LOOKS)
        w = look_weights(self.last_look_s[idx], stamp_s, self.config.landmarks.look_interval_s)
        return float(np.mean(w)) * scan_lost_evidence(rate, hit[idx])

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
        w = look_weights(self.last_look_s[idx], stamp_s, self.config.landmarks.look_interval_s)
        self.looks[idx] += w
        self.hits[idx] += w * hit[idx]
        self.evidence.look(self.log_odds, self.last_look_s, idx, ranges_m[idx], hit[idx],
                           stamp_s, self.clutter_log_odds)
        return int(idx.size) > len(matched)

    def established(self, n: int) -> npt.NDArray[np.bool_]:
        """Landmarks matched in at least ``match_established_min`` scans."""
        return self.matched[:n] >= self.config.consistency.match_established_min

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
