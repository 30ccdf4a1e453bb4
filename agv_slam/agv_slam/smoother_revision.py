"""How ``estimator: smoother`` takes pairings back: the decisions over the lag window, in
numpy (:mod:`agv_slam.smoother` applies them to the graph).

After each update, every range-bearing measurement whose pose is still in the window is
checked against the smoothed estimate (Eq. 8 at the new poses and landmarks,
:func:`agv_slam.smoother_association.residual_d2` against the association gate). One beyond
the gate is taken back and re-paired with the landmark it fits now (the only one within the gate,
not yet paired with that pose), or dropped. A landmark whose newest sightings were
taken back :data:`MOVING_MIN_REJECTS` times in a row, each detected farther from the point
than the one before, no longer fits one static point (a standing robot that drove off):
removed with its factors, as are the landmarks whose
existence evidence failed. Two landmarks that converged closer than
``landmarks.min_separation_m`` are one: the one matched less often is removed and its
window measurements re-paired with the other. Design notes: ``docs/design.md``
(smoother.py: the smoothing back end).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from agv_slam.observation_model import detections_to_map, predict_range_bearing
from agv_slam.smoother_association import predict_pairs, residual_d2

FloatArray = npt.NDArray[np.float64]

#: A landmark whose newest sightings were taken back this many times in a row (within the
#: lag, none kept since), each farther from it than the one before, does not fit one static
#: point: removed with its factors.
MOVING_MIN_REJECTS = 3


@dataclass
class Measurement:
    """A range-bearing factor in the window: its pose key, landmark id, laser (r, b), stamp."""

    pose: int
    landmark: int
    z: FloatArray
    stamp_s: float


@dataclass
class Revision:
    """What one pass over the window decided."""

    remove: list[int] = field(default_factory=list)  # factor indices taken out of the graph
    add: list[Measurement] = field(default_factory=list)  # pairings made (re-paired, merged)
    drop: list[int] = field(default_factory=list)  # landmark ids removed from the map
    rejected: int = 0  # measurements whose post-fit residual left the gate
    moving: int = 0  # landmarks removed as moving objects
    merged: int = 0  # landmarks merged into a nearer-than-separation neighbour


@dataclass(frozen=True)
class WindowTest:
    """The constants of a pass: gate (χ², 2 dof), R, the laser mount, the lag [s], the
    landmark separation [m] and whether the map may change."""

    gate_chi2: float
    R: FloatArray
    mount: tuple[float, float, float]
    lag_s: float
    min_separation_m: float
    allow_changes: bool


def revise(meas: dict[int, Measurement], poses: dict[int, FloatArray],
           landmarks: dict[int, FloatArray], matched: dict[int, int],
           rejects: dict[int, deque[tuple[float, float]]], failing: set[int], stamp_s: float,
           test: WindowTest) -> Revision:
    """One pass over the window's measurements ``meas`` (factor index → measurement; taken
    ones are removed from it) at the smoothed ``poses`` (key → X, Y, θ) and ``landmarks``
    (id → x, y; the active map, in slot order); ``matched`` counts each landmark's matched
    scans (which of two merged ones stays), ``rejects`` the (stamp, distance of the
    detected point from the landmark [m]) of each landmark's taken-back sightings (updated), ``failing`` the ids whose existence evidence failed."""
    out = Revision()
    ids = list(landmarks)
    xy = np.array([landmarks[i] for i in ids]).reshape(-1, 2)
    fs = list(meas)
    if fs:
        ms = [meas[f] for f in fs]
        zhat = predict_pairs(np.array([poses[m.pose] for m in ms]),
                             np.array([landmarks[m.landmark] for m in ms]), test.mount)
        d2 = residual_d2(np.array([m.z for m in ms]), zhat, test.R)
        bad = [f for f, d in zip(fs, d2.tolist(), strict=True) if d > test.gate_chi2]
    else:
        bad = []
    bad_set = set(bad)
    paired = ({(o.pose, o.landmark) for f, o in meas.items() if f not in bad_set}
              if bad else set())
    for f in bad:
        m = meas.pop(f)
        out.remove.append(f)
        seen = detections_to_map(poses[m.pose], m.z.reshape(1, 2), test.mount)[0]
        rejects.setdefault(m.landmark, deque()).append(
            (m.stamp_s, float(np.hypot(*(seen - landmarks[m.landmark])))))
        if not ids:
            continue
        zh = predict_range_bearing(poses[m.pose], xy, test.mount)[0]
        dd = residual_d2(np.repeat(m.z.reshape(1, 2), len(ids), axis=0), zh, test.R)
        fits = [ids[j] for j in np.flatnonzero(dd <= test.gate_chi2).tolist()
                if ids[j] != m.landmark]
        # re-paired only where one landmark fits (two in the gate: the scan cannot tell)
        if len(fits) == 1 and (m.pose, fits[0]) not in paired:
            paired.add((m.pose, fits[0]))
            out.add.append(Measurement(m.pose, fits[0], m.z, m.stamp_s))
    out.rejected = len(bad)
    drop: set[int] = set()
    newest_kept: dict[int, float] = {}
    if any(rejects.values()):
        for o in [*meas.values(), *out.add]:
            if o.stamp_s > newest_kept.get(o.landmark, -math.inf):
                newest_kept[o.landmark] = o.stamp_s
    for lid, q in rejects.items():
        while q and q[0][0] < stamp_s - test.lag_s:
            q.popleft()
        # its newest sightings taken back in a row, each farther from the point than the
        # one before: the object they see is moving away (a landmark's noise is not ordered)
        streak = [d for t, d in q if t > newest_kept.get(lid, -math.inf)]
        if (test.allow_changes and lid in landmarks and len(streak) >= MOVING_MIN_REJECTS
                and all(b > a for a, b in zip(streak[-MOVING_MIN_REJECTS:],
                                              streak[-MOVING_MIN_REJECTS + 1:], strict=False))):
            drop.add(lid)
            out.moving += 1
    if test.allow_changes:
        drop |= failing & set(ids)
        _merge(meas, xy, ids, matched, drop, paired, out, test.min_separation_m)
    for lid in drop:
        for f in [f for f, o in meas.items() if o.landmark == lid]:
            del meas[f]
            out.remove.append(f)
        rejects.pop(lid, None)
    out.add = [a for a in out.add if a.landmark not in drop]
    out.drop = sorted(drop)
    return out


def _merge(meas: dict[int, Measurement], xy: FloatArray, ids: list[int],
           matched: dict[int, int], drop: set[int], paired: set[tuple[int, int]],
           out: Revision, separation_m: float) -> None:
    """Landmarks closer than ``separation_m``: the one matched less often joins ``drop``
    and its window measurements are re-paired with the other (where that pose has none)."""
    n = len(ids)
    if separation_m <= 0.0 or n < 2:
        return
    diff = xy[:, None, :] - xy[None, :, :]
    close = np.argwhere(np.triu(np.einsum("abk,abk->ab", diff, diff) < separation_m ** 2, 1))
    if close.size:
        paired |= {(o.pose, o.landmark) for o in [*meas.values(), *out.add]}
    for a, b in close.tolist():
        la, lb = ids[a], ids[b]
        if la in drop or lb in drop:
            continue
        keep, gone = (la, lb) if matched.get(la, 0) >= matched.get(lb, 0) else (lb, la)
        drop.add(gone)
        out.merged += 1
        for o in [*meas.values(), *out.add]:
            if o.landmark == gone and (o.pose, keep) not in paired:
                paired.add((o.pose, keep))
                out.add.append(Measurement(o.pose, keep, o.z, o.stamp_s))
