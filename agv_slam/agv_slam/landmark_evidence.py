"""Landmark existence from detections and misses: one evidence model for the whole map.

Each landmark (mapped or candidate) carries the log-odds ``ℓ = log(P(exists)/(1 − P))``
that a landmark is there. A scan that predicts it visible (in the field of view, in a range
bin of the profile, not occluded by a nearer landmark) is one look; a look adds

    matched: Δ = log(Pd(r) / Pf(r))          missed: Δ = log((1 − Pd(r)) / (1 − Pf(r)))

weighted by ``min(1, dt / look_interval_s)`` (``dt`` since the landmark's previous look:
the scans of a fast laser are not independent looks at the same scene), and ℓ is clamped
to ``±max_log_odds`` (how long a landmark seen for a long time survives being missed).
``Pd(r)`` is the probability that the detector reports a landmark predicted visible at
range r; ``Pf(r)`` that it reports one where there is none (clutter taken for a rod,
another robot's marker): both per range bin, measured from data by
``python -m bench.detection_profile`` (docs/results/detection_profile.md) and held by the
params file. A candidate enters the map at ``ℓ ≥ confirm_log_odds``, a landmark leaves it
at ``ℓ ≤ retire_log_odds``, and its place keeps the ℓ it left with: a new candidate there
starts from it. Where ``Pd ≈ Pf`` (a rod between two beams from afar, a leg that looks like a
rod) a look carries no evidence either way; where the sensor cannot miss a rod, a miss
counts (a bin where Pd ≤ Pf gives neither: the increments are clipped at 0).

Where the world holds clutter the detector can take for a landmark (a table leg from afar),
``Pc(r)``, the probability that a look at such an object finds a detection on it, gives a
second log-odds per landmark, landmark versus clutter, from the same looks: far off, where
both are detected alike, a look tells nothing; near, where the detector resolves a rod from
a leg, a miss counts against. A landmark is retired when either log-odds falls to
``retire_log_odds``, and a candidate whose place says clutter is not mapped until near looks
say otherwise. Design notes: ``docs/design.md`` (## Association and map).

Numpy; :meth:`EvidenceModel.look` runs a compiled kernel (:mod:`agv_slam.kernels`,
identical results).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from agv_msgs_py.config import ConfigError, param, validate_fields
from agv_slam import kernels

FloatArray = npt.NDArray[np.float64]

#: Constants of the evidence model and of the map's visibility (docs/design.md, "Landmark
#: evidence"): look interval [s], log-odds bound, confirm (99 %) and retire (1 %) thresholds.
LOOK_INTERVAL_S = 0.2
MAX_LOG_ODDS = 12.0
CONFIRM_LOG_ODDS = 4.6
RETIRE_LOG_ODDS = -4.6
#: Radius of the disc around a landmark that hides what lies behind it [m]: the diameter of
#: the paper's 5 cm rods (Sec. 3), so that a rod within a rod's width of the line of sight
#: to another hides it (docs/design.md, "Landmark evidence").
OCCLUSION_RADIUS_M = 0.05
#: Landmark slots preallocated in the state (it grows by doubling).
INITIAL_LANDMARK_CAPACITY = 32

#: Probabilities are kept inside [P_FLOOR, 1 − P_FLOOR] (a profile entry of 0 or 1 would
#: make one look decisive for ever).
P_FLOOR = 1e-3


@dataclass(frozen=True)
class LandmarksConfig:
    """The ``landmarks.*`` parameters: visibility, the sensor's detection profile, candidates,
    the map's size."""

    range_edges_m: tuple[float, ...] = param(
        [0.2, 2.0, 4.0, 6.0, 7.5], "Range bins of the detection profile, increasing edges "
        "[m]: a landmark is predicted visible from the first to the last edge", min=0.0,
        max=1e4, read_only=True)
    detection_probability: tuple[float, ...] = param(
        [1.0, 1.0, 0.997, 0.848], "Probability that the detector reports a landmark predicted "
        "visible in each range bin (one value per bin)", min=0.0, max=1.0, read_only=True)
    false_probability: tuple[float, ...] = param(
        [0.0, 0.0, 0.0, 0.0], "Probability that a look at a place with no landmark finds a "
        "detection within tentative_radius_m of it, per range bin (clutter taken for a rod)", min=0.0, max=1.0, read_only=True)
    clutter_probability: tuple[float, ...] = param(
        [0.0, 0.0, 0.0, 0.0], "Probability that a look at a clutter object (a table leg, a "
        "post: something the detector can take for a landmark) finds a detection on it, per "
        "range bin; where it is above 0 a second log-odds, landmark versus clutter, is kept "
        "(a miss where the detector resolves a landmark from clutter counts against it) and "
        "a landmark whose value falls to retire_log_odds is retired (all 0, of any length: no "
        "clutter known)",
        min=0.0, max=1.0, read_only=True)
    half_fov_rad: float = param(
        1.48, "A landmark is predicted visible within this bearing of the sensor's axis (and "
        "between the first and the last of range_edges_m) [rad]", min=0.0, max=math.pi)
    tentative_radius_m: float = param(0.15, "Radius matching a detection to a candidate [m]",
                                      min=1e-3, max=10.0)
    tentative_timeout_s: float = param(2.0, "A candidate not sighted for this long is dropped "
                                       "[s]", min=0.0, max=1e4)
    tentative_min_span_s: float = param(
        0.0, "A candidate enters the map only once its sightings span this long: a walking "
        "person's legs stay put for a fraction of a second, a rod for as long as it is in "
        "view (0: any) [s]", min=0.0, max=1e4)
    tentative_max_speed_m_s: float = param(
        0.0, "... and only while the least-squares line through its sightings moves slower "
        "than this (a moving object's sightings drift; 0: not checked) [m/s]", min=0.0,
        max=100.0)
    min_separation_m: float = param(
        0.1, "A new candidate closer than this to a landmark is discarded, and two landmarks "
        "that converge closer than this are merged (no duplicates) [m]", min=0.0, max=10.0)
    max_count: int = param(1000, "Landmarks the state may hold (more are refused)",
                           min=1, max=100000, read_only=True)
    # --- constants of the model, not parameters (docs/design.md, landmark evidence);
    # --- tests and benchmarks construct other values --------------------------------------
    #: looks closer together than this count as a fraction of one: the scene does not change
    #: between two scans of a fast laser [s]
    look_interval_s: float = LOOK_INTERVAL_S
    #: bound of the existence log-odds: a landmark seen for a long time is retired after
    #: about (max_log_odds - retire_log_odds) / |miss evidence| looks without it
    max_log_odds: float = MAX_LOG_ODDS
    #: a candidate whose log-odds reaches this enters the map (log 99: 99 %)
    confirm_log_odds: float = CONFIRM_LOG_ODDS
    #: a landmark whose log-odds falls to this leaves it (1 %)
    retire_log_odds: float = RETIRE_LOG_ODDS
    #: a nearer landmark closer than this to the line of sight hides one (discs of this
    #: radius around both) [m]
    occlusion_radius_m: float = OCCLUSION_RADIUS_M
    #: preallocated landmark slots of the state (grows x2 up to max_count)
    initial_capacity: int = INITIAL_LANDMARK_CAPACITY

    def __post_init__(self) -> None:
        validate_fields(self)
        edges = self.range_edges_m
        k = len(edges) - 1
        if k < 1 or any(b <= a for a, b in zip(edges, edges[1:], strict=False)):
            raise ConfigError("range_edges_m", f"{list(edges)}: at least two increasing edges")
        if len(self.clutter_probability) != k and not any(self.clutter_probability):
            # none known (all 0, e.g. the default beside another file's bins): one 0 per bin
            object.__setattr__(self, "clutter_probability", (0.0,) * k)
        for name in ("detection_probability", "false_probability", "clutter_probability"):
            if len(getattr(self, name)) != k:
                raise ConfigError(name, f"{len(getattr(self, name))} values for {k} range bins "
                                  f"of range_edges_m")
        if not self.retire_log_odds < self.confirm_log_odds <= self.max_log_odds:
            raise ConfigError("confirm_log_odds",
                              f"{self.confirm_log_odds} must lie in (retire_log_odds "
                              f"{self.retire_log_odds}, max_log_odds {self.max_log_odds}]")
        if self.retire_log_odds <= -self.max_log_odds:
            raise ConfigError("retire_log_odds", f"{self.retire_log_odds} must exceed "
                              f"-max_log_odds {-self.max_log_odds}")

    def without_evidence(self) -> LandmarksConfig:
        """The same ranges with looks that carry no evidence: every sighting maps a candidate
        (``confirm_log_odds`` 0) and no landmark is retired (the oracle and benchmark runs
        that isolate association)."""
        return replace(self, false_probability=self.detection_probability,
                       clutter_probability=tuple(0.0 for _ in self.detection_probability),
                       confirm_log_odds=0.0)

    @property
    def min_range_m(self) -> float:
        """Nearest range at which a landmark is predicted visible [m]."""
        return float(self.range_edges_m[0])

    @property
    def max_range_m(self) -> float:
        """Farthest range at which a landmark is predicted visible [m]."""
        return float(self.range_edges_m[-1])


class EvidenceModel:
    """The evidence of one look, per landmark, from an :class:`LandmarksConfig`."""

    def __init__(self, config: LandmarksConfig) -> None:
        self.config = config
        self._edges = np.asarray(config.range_edges_m, dtype=float)
        pd = np.clip(np.asarray(config.detection_probability, dtype=float), P_FLOOR,
                     1.0 - P_FLOOR)
        pf = np.clip(np.asarray(config.false_probability, dtype=float), P_FLOOR,
                     1.0 - P_FLOOR)
        self._pd = pd
        # a match is never evidence against a landmark, a miss never for one (where clutter
        # is detected as often as a rod, Pd <= Pf: the look tells nothing)
        self._hit = np.maximum(np.log(pd / pf), 0.0)
        self._miss = np.minimum(np.log((1.0 - pd) / (1.0 - pf)), 0.0)
        self._edge_list = self._edges.tolist()
        self._hit_list = self._hit.tolist()
        self._miss_list = self._miss.tolist()
        pc_raw = np.asarray(config.clutter_probability, dtype=float)
        pc = np.clip(pc_raw, P_FLOOR, 1.0 - P_FLOOR)
        known = pc_raw > 0.0
        #: landmark versus clutter: the same looks against the clutter's detection profile
        self._hit_c = np.where(known, np.maximum(np.log(pd / pc), 0.0), 0.0)
        self._miss_c = np.where(known, np.minimum(np.log((1.0 - pd) / (1.0 - pc)), 0.0), 0.0)
        self._clutter_known = bool(known.any())

    def bins(self, ranges_m: npt.ArrayLike) -> npt.NDArray[np.intp]:
        """Range bin of each range (−1 outside the profile)."""
        r = np.asarray(ranges_m, dtype=float)
        k = np.searchsorted(self._edges, r, side="right") - 1
        inside = (r >= self._edges[0]) & (r <= self._edges[-1])
        k = np.minimum(k, self._edges.size - 2)
        return np.where(inside, k, -1).astype(np.intp)

    def detection_probability(self, ranges_m: npt.ArrayLike) -> FloatArray:
        """Pd at each range (0 outside the profile)."""
        k = self.bins(ranges_m)
        return np.where(k >= 0, self._pd[np.maximum(k, 0)], 0.0)

    def look(self, log_odds: FloatArray, last_look_s: FloatArray, index: npt.ArrayLike,
             ranges_m: npt.ArrayLike, matched: npt.ArrayLike, stamp_s: float,
             clutter_log_odds: FloatArray | None = None) -> None:
        """Add one look's evidence to ``log_odds[index]`` in place (and stamp ``last_look_s``);
        the landmark-versus-clutter evidence to ``clutter_log_odds[index]`` if given.

        ``ranges_m``: each landmark's predicted range [m] (outside the profile: no look,
        unless matched);
        ``matched``: whether this scan's detections matched it; ``last_look_s``: the time of
        its previous look [s] (NaN: none yet, a full look).
        """
        idx = np.asarray(index, dtype=np.intp)
        if not idx.size:
            return
        r = np.asarray(ranges_m, dtype=float)
        hit = np.asarray(matched, dtype=bool)
        kc = kernels.compiled()
        if (kc is not None and r.shape == idx.shape == hit.shape and idx.ndim == 1
                and all(a.dtype == np.float64 and a.flags.c_contiguous
                        for a in (log_odds, last_look_s, *(() if clutter_log_odds is None
                                                           else (clutter_log_odds,))))
                and kc.evidence_look(
                    log_odds, last_look_s, np.ascontiguousarray(idx),
                    np.ascontiguousarray(r), np.ascontiguousarray(hit), float(stamp_s),
                    self._edges, self._hit, self._miss, float(self.config.look_interval_s),
                    float(self.config.max_log_odds),
                    clutter_log_odds if self._clutter_known else None,
                    self._hit_c, self._miss_c)):
            return  # the code below in one loop (False: indices repeated, run it)
        e = self._edges
        # a match just outside the profile (its estimate a noise's width past an edge) is
        # a detection all the same: the nearest bin's evidence; a miss there is no look
        ok = ((r >= e[0]) & (r <= e[-1])) | (hit & np.isfinite(r))
        if not ok.all():
            idx, r, hit = idx[ok], r[ok], hit[ok]
        k = np.clip(np.searchsorted(e, r, side="right") - 1, 0, self._hit.size - 1)
        delta = np.where(hit, self._hit[k], self._miss[k])
        c = self.config
        w = None
        if c.look_interval_s > 0.0:
            dt = stamp_s - last_look_s[idx]
            w = np.where(np.isfinite(dt), np.clip(dt / c.look_interval_s, 0.0, 1.0), 1.0)
            delta *= w
        bound = c.max_log_odds
        log_odds[idx] = np.clip(log_odds[idx] + delta, -bound, bound)
        if clutter_log_odds is not None and self._clutter_known:
            delta_c = np.where(hit, self._hit_c[k], self._miss_c[k])
            if w is not None:
                delta_c *= w
            clutter_log_odds[idx] = np.clip(clutter_log_odds[idx] + delta_c, -bound, bound)
        last_look_s[idx] = stamp_s

    def map_match_evidence(self, ranges_m: npt.ArrayLike, matched: npt.ArrayLike) -> float:
        """Evidence of one full look at the map: the sum over the landmarks predicted visible
        (``ranges_m``) of each one's evidence, matched or missed.

        Read as the log-likelihood ratio of "the estimate is on its map" (each landmark is
        detected with Pd) against "it is not" (a landmark is matched only as often as a
        detection falls on an empty place, Pf): what :class:`OnMapEvidence` adds up. As in
        :meth:`look`, a match just outside the profile counts in the nearest bin, a miss there
        is no look."""
        # a scan predicts a handful of landmarks visible: plain floats beat numpy's per-call
        # overhead here (this runs once per scan)
        edges, hits, misses = self._edge_list, self._hit_list, self._miss_list
        lo, hi, last = edges[0], edges[-1], len(hits) - 1
        total = 0.0
        for r, h in zip(np.asarray(ranges_m, dtype=float).reshape(-1).tolist(),
                        np.asarray(matched, dtype=bool).reshape(-1).tolist(), strict=True):
            if not lo <= r <= hi and not (h and math.isfinite(r)):
                continue
            k = min(max(bisect.bisect_right(edges, r) - 1, 0), last)
            total += hits[k] if h else misses[k]
        return total

    def seen_evidence(self, ranges_m: npt.ArrayLike, seen: npt.NDArray[np.bool_],
                      updated: list[int]) -> float:
        """:meth:`map_match_evidence` of the landmarks ``seen`` (a mask over every landmark,
        ``ranges_m`` their predicted ranges), those in ``updated`` matched."""
        hit = np.zeros(seen.size, dtype=bool)
        hit[updated] = True
        return self.map_match_evidence(np.asarray(ranges_m)[seen], hit[seen])

    def hit_evidence(self, range_m: float) -> float:
        """Evidence of one full look that matched at ``range_m`` (0 outside the profile)."""
        k = int(self.bins([range_m])[0])
        return float(self._hit[k]) if k >= 0 else 0.0

    def looks_to_retire(self, range_m: float) -> float:
        """Full looks without a match that take a landmark from ``max_log_odds`` to
        ``retire_log_odds`` at ``range_m`` (inf where a miss carries no evidence)."""
        k = int(self.bins([range_m])[0])
        miss = float(self._miss[k]) if k >= 0 else 0.0
        c = self.config
        return math.inf if miss >= 0.0 else (c.max_log_odds - c.retire_log_odds) / -miss


class OnMapEvidence:
    """Log-odds that the estimate is on its map, from the map's evidence at each look.

    The existence model of one landmark applied to the whole map: each applied detection set
    adds :meth:`EvidenceModel.map_match_evidence` of the established landmarks it predicted
    visible, weighted by ``min(1, dt / look_interval_s)`` (``dt`` since the previous set: a
    landmark missed in one look is likely missed in the next, for longer with some sensors
    than others: ``consistency.look_interval_s``, measured by ``make detection-profile``;
    default the existence evidence's own), clamped to ``±max_log_odds``; at or below
    ``retire_log_odds`` the estimate is lost. Starts at ``max_log_odds`` (a known pose or one
    just relocalized). How many misses that takes follows from the sensor's detection profile:
    a near rod that cannot be missed weighs several far ones that often fall between two beams
    (docs/design.md, "Landmark evidence").
    """

    def __init__(self, config: LandmarksConfig, look_interval_s: float | None = None) -> None:
        self.max_log_odds = float(config.max_log_odds)
        self.lost_log_odds = float(config.retire_log_odds)
        self.look_interval_s = float(config.look_interval_s if look_interval_s is None
                                     else look_interval_s)
        self.log_odds = self.max_log_odds
        self._last_s = math.nan

    def reset(self) -> None:
        """On the map (a new pose: a reset or a relocalization)."""
        self.log_odds = self.max_log_odds
        self._last_s = math.nan

    @property
    def lost(self) -> bool:
        """The log-odds is at or below ``retire_log_odds``."""
        return self.log_odds <= self.lost_log_odds

    def add(self, evidence: float, stamp_s: float) -> bool:
        """One applied detection set's map evidence (a full look's) at ``stamp_s`` [s];
        returns :attr:`lost`."""
        dt = stamp_s - self._last_s
        w = 1.0 if not math.isfinite(dt) or self.look_interval_s <= 0.0 else \
            min(1.0, max(0.0, dt / self.look_interval_s))
        self._last_s = stamp_s
        bound = self.max_log_odds
        self.log_odds = min(bound, max(-bound, self.log_odds + w * float(evidence)))
        return self.lost
