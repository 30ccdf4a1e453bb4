"""The map kept up to date with each scan (paper Sec. 2.3): association, the update, the
landmarks' records, merges and deletions, and new landmarks through the tentative list.

Pure numpy; :meth:`agv_slam.ekf.EkfSlam.observe` is :func:`observe_scan` on the filter (the
compressed EKF's active filter is an EkfSlam too, its steps recorded by its step listener).
The rules that decide a landmark's life are :mod:`agv_slam.landmark_lifecycle`. Design
notes: ``docs/design.md`` (## Association and map).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from agv_slam.association import gate_probability, predicted_visible
from agv_slam.observation_model import laser_in_map, valid_detections

if TYPE_CHECKING:
    from agv_slam.ekf import EkfSlam


@dataclass(frozen=True)
class ObservationReport:
    """What :func:`observe_scan` did with one set of detections."""

    n_detections: int
    updated: tuple[int, ...]  # landmark index per applied update
    initialized: tuple[int, ...]  # landmark indices added to the state
    tentative: int  # detections that fed the tentative list
    ambiguous: int  # detections discarded (between gate and new threshold, or too close)
    refused: int  # invalid detections (non-finite, too close) or state full
    nis: tuple[float, ...]  # normalized innovation squared of each update
    #: detections individually compatible with a landmark but not in the jointly compatible
    #: set, or dropped when the gate was re-checked at the update (outliers near a landmark)
    rejected: int = 0
    deleted: int = 0  # landmarks deleted for failing their visibility record
    merged: int = 0  # landmarks merged into another one (converged closer than the separation)
    association: str = "nn"  # Association.method
    #: established landmarks (matched in ≥ ``match_established_min`` scans before this one)
    #: predicted visible at the prior estimate (in range and field of view, not occluded;
    #: the matched ones counted in), and how many of them this scan matched — the monitor's
    #: starvation test (ghosts mapped after a kidnap are matched, the old map is not)
    established_visible: int = 0
    established_matched: int = 0
    #: their evidence as one look at the map (EvidenceModel.map_match_evidence): the
    #: monitor's on-map log-odds adds it up
    map_evidence: float = 0.0
    #: pairings taken back after the update (``estimator: smoother``: measurements in the
    #: window whose post-fit residual left the gate, re-paired or dropped)
    revised: int = 0
    #: optimizer failures in this scan (the smoother fell back to its last good estimate)
    solver_failures: int = 0



def observe_scan(ekf: EkfSlam, z: npt.ArrayLike, stamp_s: float, allow_new: bool = True
                 ) -> ObservationReport:
    """Associate, update and manage the map with one set of (range, bearing) detections.

    The matches are applied in one stacked update (``batch_update``; joint gate
    re-checked) or one at a time, each re-linearized and re-gated at the updated
    estimate. Every landmark's visibility record counts the scan (predicted visible
    at the prior estimate: in range, in the field of view, not occluded by a nearer
    landmark; matched). Then landmarks that converged closer than
    ``min_landmark_separation_m`` to an updated one are merged, and landmarks whose
    record fails are deleted (marginalized). New candidates go through the tentative
    list and enter the state after ``min_sightings`` sightings, initialized from the
    latest one. ``allow_new`` False (an inconsistent filter) freezes the map: no new
    landmarks (refused), no merges, no deletions.
    """
    c = ekf.config
    zz, refused = valid_detections(z)
    n_detections = zz.shape[0] + refused
    life = ekf.life
    life.retire_tentatives(stamp_s)
    ekf.begin_scan(round(stamp_s * 1e9))
    n0 = ekf.n_landmarks
    assoc, zhat, system = ekf.associate_with_predictions(zz)
    visible = (predicted_visible(zhat, c.landmarks.max_range_m, c.landmarks.half_fov_rad,
                                 c.landmarks.occlusion_radius_m, c.landmarks.min_range_m)
               if n0 else np.zeros(0, dtype=bool))
    rejected = len(assoc.rejected)
    updated: list[int] = []
    nis: list[float] = []
    if assoc.matches and c.batch_update and system is not None:
        rows = assoc.pairs if assoc.method.startswith("jcbb") else None
        kept, nis_kept = ekf.update_pairs(system, rows,
                                           gate_probability(c.association.gate_chi2))
        updated = [int(system.pairs[q, 1]) for q in kept]
        nis = list(nis_kept)
        rejected += len(assoc.matches) - len(kept)
    else:
        for i, j in assoc.matches:
            v, applied = ekf.update_gated(j, zz[i], c.association.gate_chi2)
            if applied:
                updated.append(j)
                nis.append(v)
            else:
                rejected += 1
    est_visible, est_matched, map_evidence = life.established_looks(visible, updated, zhat[:, 0])
    missed = bool(n0) and life.record_scan(visible, updated, zhat[:, 0] if n0 else
                                           np.zeros(0), stamp_s)
    merged = deleted = 0
    if allow_new and ekf.n_landmarks:
        merged = ekf.merge_converged(updated)
        if missed or merged:
            failing = ekf.failing_landmarks()
            ekf.remember_deleted(failing)
            ekf.marginalize_landmarks(failing)
            deleted = len(failing)
    ambiguous = len(assoc.ambiguous)
    initialized: list[int] = []
    tentative = 0
    sighted: dict[int, int] = {}  # tentative → the detection that sighted it in this scan
    if assoc.new and not allow_new:
        refused += len(assoc.new)
    elif assoc.new:
        cand = zz[list(assoc.new)]
        sighted, close = life.sight_candidates(ekf.observation_to_map(cand), ekf.landmarks(),
                                               stamp_s)
        ambiguous += close
        tentative = len(sighted)
    if allow_new:
        sx, sy, _dsx, _dsy, yaw = laser_in_map(ekf.x[:3], c.robot.laser_mount_pose)
        life.look_at_tentatives(np.array((sx, sy, yaw)), set(sighted), stamp_s,
                                c.landmarks.half_fov_rad)
        added: set[int] = set()
        for t_idx in sorted(sighted):
            if not life.confirmed(t_idx):
                continue
            if ekf.n_landmarks >= c.landmarks.max_count:
                refused += 1
                continue
            j = ekf.add_landmark(cand[sighted[t_idx]], life.tentatives.log_odds[t_idx])
            life.clutter_log_odds[j] = life.tentatives.clutter_log_odds[t_idx]
            initialized.append(j)
            added.add(t_idx)
        if added:
            life.tentatives.keep([t for t in range(len(life.tentatives)) if t not in added])
    return ObservationReport(n_detections, tuple(updated), tuple(initialized), tentative,
                             ambiguous, refused, tuple(nis), rejected, deleted, merged,
                             assoc.method,
                             established_visible=est_visible,
                             established_matched=est_matched, map_evidence=map_evidence)


def merge_converged(ekf: EkfSlam, candidates: Iterable[int]) -> int:
    """Merge landmarks closer than ``min_landmark_separation_m`` to one of ``candidates``.

    Of a pair, the landmark matched more often is kept. If the fusion's NIS exceeds
    ``new_landmark_chi2`` the two are distinct points closer than the sensor can tell
    apart: the other one is deleted without fusing. Returns the landmarks removed.
    """
    sep = ekf.config.landmarks.min_separation_m
    if sep <= 0.0 or ekf.n_landmarks < 2:
        return 0
    cand = sorted({int(j) for j in candidates})
    if not cand:
        return 0
    L = ekf.landmarks()
    diff = L[cand][:, None, :] - L[None, :, :]
    close = np.einsum("knc,knc->kn", diff, diff) < sep * sep
    if int(np.count_nonzero(close)) <= len(cand):  # only each candidate itself
        return 0
    cur = {j: j for j in cand}  # original → current index (−1: gone)
    removed = 0
    for u in sorted(cur):
        cu = cur[u]
        if cu < 0 or ekf.n_landmarks < 2:
            continue
        lms = ekf.landmarks()
        dist = np.hypot(*(lms - lms[cu]).T)
        dist[cu] = np.inf
        near = int(np.argmin(dist))
        if dist[near] >= sep:
            continue
        matched = ekf.life.matched
        keep, drop = (cu, near) if matched[cu] >= matched[near] else (near, cu)
        o, x, P = ekf.landmark_offset, ekf.x, ekf.P  # views of the state as it is now
        a, b = o + 2 * keep, o + 2 * drop
        nu = x[b:b + 2] - x[a:a + 2]
        Pd = (P[a:a + 2, a:a + 2] + P[b:b + 2, b:b + 2]
              - P[a:a + 2, b:b + 2] - P[b:b + 2, a:a + 2])
        try:
            nis = float(nu @ np.linalg.solve(Pd, nu))
        except np.linalg.LinAlgError:
            nis = 0.0
        if nis <= ekf.config.association.new_landmark_chi2:
            ekf.fuse_landmarks(keep, drop)
        else:
            ekf.marginalize_landmarks([drop])
        removed += 1
        for v, cv in cur.items():
            cur[v] = -1 if cv == drop else (cv - 1 if cv > drop else cv)
    return removed
