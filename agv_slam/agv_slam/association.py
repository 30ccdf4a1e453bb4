"""Data association for EKF-SLAM: Mahalanobis nearest neighbour, joint compatibility (JCBB)
and visibility; the candidates' list is :mod:`agv_slam.landmark_lifecycle`'s.

Design notes: ``docs/design.md`` (agv_slam/agv_slam/association.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
import numpy.typing as npt

from agv_msgs_py.config import ConfigError, param, validate_fields
from agv_slam import kernels
from agv_slam.chi2 import chi2_quantile_even_dof

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]


@dataclass(frozen=True)
class Association:
    """Outcome of an association (indices into the detections)."""

    matches: tuple[tuple[int, int], ...]  # (detection, landmark), sorted by detection
    new: tuple[int, ...]
    ambiguous: tuple[int, ...]
    #: individually compatible with a landmark but left out of the jointly compatible set
    rejected: tuple[int, ...] = ()
    method: str = "nn"  # "nn", "jcbb", "jcbb_capped" (node budget hit), "nn_fallback"
    nodes: int = 0  # branch-and-bound nodes expanded
    pairs: tuple[int, ...] = ()  # JCBB: the matches as indices into the compatible pairs


def mahalanobis_table(z: FloatArray, zhat: FloatArray, S: FloatArray) -> FloatArray:
    """(m, n) squared Mahalanobis distances of m observations to n predictions.

    ``z`` (m, 2) and ``zhat`` (n, 2) are (range, bearing); ``S`` (n, 2, 2) the innovation
    covariances. The 2×2 inverses are closed-form.
    """
    kc = kernels.compiled()
    if kc is not None:
        return kc.mahalanobis(np.ascontiguousarray(z, dtype=float),  # type: ignore[no-any-return]
                              np.ascontiguousarray(zhat, dtype=float),
                              np.ascontiguousarray(S, dtype=float))
    nu = z[:, None, :] - zhat[None, :, :]
    # wrapped to [−π, π) (one remainder instead of sin, cos and atan2; same square)
    nu[..., 1] = np.remainder(nu[..., 1] + math.pi, 2.0 * math.pi) - math.pi
    a, b, c, d = S[:, 0, 0], S[:, 0, 1], S[:, 1, 0], S[:, 1, 1]
    det = a * d - b * c
    n0, n1 = nu[..., 0], nu[..., 1]
    return (d * n0 * n0 - (b + c) * n0 * n1 + a * n1 * n1) / det


def associate_nearest_neighbour(d2: FloatArray, gate: float, new_threshold: float
                                ) -> Association:
    """Apply the module's rules to an (m, n) table of squared Mahalanobis distances."""
    m, n = d2.shape
    if n == 0:
        return Association((), tuple(range(m)), ())
    order = np.argsort(d2, axis=1, kind="stable")
    rows = np.arange(m)
    best = order[:, 0]
    d_best = d2[rows, best]
    d_second = d2[rows, order[:, 1]] if n > 1 else np.full(m, np.inf)
    new = [i for i in range(m) if d_best[i] > new_threshold]
    ambiguous = [i for i in range(m)
                 if gate <= d_best[i] <= new_threshold or (d_best[i] < gate and d_second[i] < gate)]
    claims: dict[int, int] = {}
    for i in range(m):
        if d_best[i] < gate and d_second[i] >= gate:
            j = int(best[i])
            other = claims.get(j)
            if other is None or d_best[i] < d_best[other]:
                if other is not None:
                    ambiguous.append(other)
                claims[j] = i
            else:
                ambiguous.append(i)
    matches = tuple(sorted((i, j) for j, i in claims.items()))
    return Association(matches, tuple(new), tuple(sorted(ambiguous)))


# --- joint compatibility (Neira & Tardós 2001) ---------------------------------------------
def gate_probability(gate_chi2_2dof: float) -> float:
    """Confidence of a 2-dof χ² gate: ``1 − exp(−gate/2)`` (the joint gates use the same)."""
    return -math.expm1(-0.5 * gate_chi2_2dof)


def compatible_pairs(d2: FloatArray, gate: float) -> IntArray:
    """(M, 2) (detection, landmark) pairs with ``d²`` below the gate, by detection then d²."""
    kc = kernels.compiled()
    if kc is not None:
        return kc.compatible(np.ascontiguousarray(d2, dtype=float), gate)  # type: ignore[no-any-return]
    pairs = np.argwhere(d2 < gate).astype(np.intp, copy=False)  # by detection, landmark
    det = pairs[:, 0].tolist()
    if len(set(det)) < len(det):  # some detection has several candidates: nearest first
        pairs = pairs[np.lexsort((d2[pairs[:, 0], pairs[:, 1]], pairs[:, 0]))]
    return pairs


def joint_nis(S: FloatArray, nu: FloatArray) -> tuple[float, FloatArray]:
    """Joint NIS ``νᵀ S⁻¹ ν`` of stacked innovations, and the whitened ``w = L⁻¹ ν``.

    ``S = L Lᵀ`` (Cholesky); ``|w|²`` split in consecutive pairs is the NIS each
    observation would have in a sequential update in the stacking order (linear model).
    Raises ``np.linalg.LinAlgError`` if S is not positive definite.
    """
    L = np.linalg.cholesky(S)
    w = np.linalg.solve(L, nu)
    return float(w @ w), w


def joint_compatibility_bb(pairs: IntArray, nu: FloatArray, S_pairs: FloatArray,
                           probability: float, max_nodes: int
                           ) -> tuple[list[int], float, int, bool]:
    """JCBB (Neira & Tardós 2001): the largest jointly compatible set of pairings.

    ``pairs`` (M, 2) are the individually compatible (detection, landmark) pairs (from
    :func:`compatible_pairs`), ``nu`` (M, 2) their innovations and ``S_pairs`` (2M, 2M)
    the covariance of all the stacked innovations (``H_p P H_qᵀ``, plus R on the
    diagonal blocks). A hypothesis pairs each detection with at most one landmark and
    each landmark with at most one detection; it is jointly compatible if its joint NIS
    is below the χ²(2k) quantile at ``probability``. Depth-first over the detections
    (fewest candidates first, candidates by individual d²), the joint NIS extended by
    one 2×2 Cholesky step per node; a branch is cut when even pairing every remaining
    detection cannot beat the best (more pairings, or as many with a lower joint NIS).

    Returns the chosen pair indices, their joint NIS, the nodes expanded and whether
    ``max_nodes`` stopped the search (then the best hypothesis found so far).
    """
    M = pairs.shape[0]
    if M == 0:
        return [], 0.0, 0, False
    groups: dict[int, list[int]] = {}
    for p, i in enumerate(pairs[:, 0].tolist()):
        groups.setdefault(i, []).append(p)
    cands = sorted(groups.values(), key=len)
    m = len(cands)
    thr = [0.0] + [chi2_quantile_even_dof(probability, 2 * k) for k in range(1, m + 1)]
    lm_of = pairs[:, 1].tolist()
    # Perfect matching (one candidate per detection, no shared landmark): one test decides.
    if m == M and len(set(lm_of)) == M:
        try:
            nis, _ = joint_nis(S_pairs, nu.reshape(-1))
        except np.linalg.LinAlgError:
            nis = math.inf
        if nis <= thr[M]:
            return list(range(M)), nis, 0, False
    nu_flat = nu.reshape(-1)
    Linv = np.zeros((2 * m, 2 * m))  # inverse Cholesky factor of the current hypothesis' S
    w = np.zeros(2 * m)  # its whitened innovation
    cols: list[int] = []  # rows of S_pairs of the current hypothesis' pairs
    sel: list[int] = []
    used: set[int] = set()
    best: list[int] = []
    best_k, best_nis = 0, math.inf
    nodes = 0
    capped = False

    def better(k_max: int, nis: float) -> bool:
        return k_max > best_k or (k_max == best_k and nis < best_nis)

    def descend(i: int, nis: float) -> None:
        nonlocal best, best_k, best_nis, nodes, capped
        k = len(sel)
        if i == m:
            if better(k, nis):
                best, best_k, best_nis = sel.copy(), k, nis
            return
        if not better(k + m - i, nis):
            return
        if nodes >= max_nodes and best_nis < math.inf:  # a first hypothesis is always found
            capped = True
            return
        nodes += 1
        k2 = 2 * k
        for p in cands[i]:
            lm = lm_of[p]
            if lm in used:
                continue
            r = 2 * p
            if k:
                L21 = S_pairs[r:r + 2, cols] @ Linv[:k2, :k2].T  # (2, 2k)
                C = S_pairs[r:r + 2, r:r + 2] - L21 @ L21.T
                e = nu_flat[r:r + 2] - L21 @ w[:k2]
                c00, c01, c11 = float(C[0, 0]), float(C[0, 1]), float(C[1, 1])
                e0, e1 = float(e[0]), float(e[1])
            else:
                c00, c01, c11 = (float(S_pairs[r, r]), float(S_pairs[r, r + 1]),
                                 float(S_pairs[r + 1, r + 1]))
                e0, e1 = float(nu_flat[r]), float(nu_flat[r + 1])
            if not c00 > 0.0:
                continue
            l11 = math.sqrt(c00)
            l21 = c01 / l11
            l22sq = c11 - l21 * l21
            if not l22sq > 0.0:
                continue
            l22 = math.sqrt(l22sq)
            w0 = e0 / l11
            w1 = (e1 - l21 * w0) / l22
            nis_new = nis + w0 * w0 + w1 * w1
            if nis_new > thr[k + 1] or not better(k + m - i, nis_new):
                continue
            inv22 = np.array(((1.0 / l11, 0.0), (-l21 / (l11 * l22), 1.0 / l22)))
            if k:
                Linv[k2:k2 + 2, :k2] = -inv22 @ L21 @ Linv[:k2, :k2]
            Linv[k2:k2 + 2, k2:k2 + 2] = inv22
            w[k2], w[k2 + 1] = w0, w1
            sel.append(p)
            cols.extend((r, r + 1))
            used.add(lm)
            descend(i + 1, nis_new)
            sel.pop()
            del cols[-2:]
            used.discard(lm)
        if better(k + m - i - 1, nis):
            descend(i + 1, nis)  # the star branch: detection i unpaired

    descend(0, 0.0)
    return sorted(best), best_nis, nodes, capped


def ambiguous_pairings(pairs: IntArray, nu: FloatArray, S_pairs: FloatArray,
                       chosen: list[int], probability: float) -> list[int]:
    """Pairings of a jointly compatible hypothesis that the scan does not decide.

    Pair ``p`` of ``chosen`` is ambiguous if its detection has another individually
    compatible landmark, not paired in ``chosen``, that can take its place with the
    hypothesis still jointly compatible (joint NIS below the χ²(2k) quantile at
    ``probability``): the other detections do not tell the two landmarks apart (one
    detection and two landmarks in its gate, or a symmetric layout). Returns those
    pair indices.
    """
    det_of = pairs[:, 0].tolist()
    if not chosen or len(set(det_of)) == len(det_of):  # no detection with a second landmark
        return []
    k = len(chosen)
    thr = chi2_quantile_even_dof(probability, 2 * k)
    lm_of = pairs[:, 1].tolist()
    used = {lm_of[p] for p in chosen}
    nu_flat = nu.reshape(-1)
    out: list[int] = []
    for t, p in enumerate(chosen):
        alts = [q for q in range(pairs.shape[0])
                if det_of[q] == det_of[p] and q != p and lm_of[q] not in used]
        for q in alts:
            hyp = chosen[:t] + [q] + chosen[t + 1:]
            r2 = (2 * np.asarray(hyp, dtype=np.intp)[:, None] + (0, 1)).reshape(-1)
            try:
                nis, _ = joint_nis(S_pairs[np.ix_(r2, r2)], nu_flat[r2])
            except np.linalg.LinAlgError:
                continue
            if nis <= thr:
                out.append(p)
                break
    return out


def associate_joint(d2: FloatArray, pairs: IntArray, nu: FloatArray, S_pairs: FloatArray,
                    gate: float, new_threshold: float, max_nodes: int,
                    chosen: list[int] | None = None, unique: bool = False) -> Association:
    """:func:`joint_compatibility_bb` on the pairs of an (m, n) d² table → an Association.

    Paired detections are matches; a detection individually compatible with some
    landmark but left out is *rejected* (an outlier near a landmark: neither an update
    nor a new landmark); the others follow the nearest-neighbour rules (beyond
    ``new_threshold`` of every landmark: new; between the gate and it: ambiguous).
    ``chosen`` (pair indices) skips the search when the caller already knows the answer
    (all pairs of a perfect matching jointly compatible). With ``unique`` a pairing
    the scan does not decide (:func:`ambiguous_pairings`) is left out and its
    detection counted ambiguous (neither an update nor a new landmark).
    """
    m, n = d2.shape
    nodes, capped = 0, False
    if chosen is None:
        chosen, _nis, nodes, capped = joint_compatibility_bb(
            pairs, nu, S_pairs, gate_probability(gate), max_nodes)
    det_of, lm_of = pairs[:, 0].tolist(), pairs[:, 1].tolist()  # Python ints, read once
    chosen = sorted(chosen, key=det_of.__getitem__)
    undecided: set[int] = set()
    if unique:
        amb = ambiguous_pairings(pairs, nu, S_pairs, chosen, gate_probability(gate))
        undecided = {det_of[p] for p in amb}
        chosen = [p for p in chosen if p not in set(amb)]
    matches = tuple((det_of[p], lm_of[p]) for p in chosen)
    paired = {i for i, _ in matches}
    compatible = set(det_of)
    rejected = tuple(sorted(compatible - paired - undecided))
    rest = [i for i in range(m) if i not in compatible]
    d_best = d2.min(axis=1).tolist() if n and rest else [math.inf] * m
    new = tuple(i for i in rest if d_best[i] > new_threshold)
    ambiguous = tuple(sorted([i for i in rest if d_best[i] <= new_threshold] + list(undecided)))
    return Association(matches, new, ambiguous, rejected,
                       "jcbb_capped" if capped else "jcbb", nodes, tuple(chosen))


# --- one scan's association, for every estimator -------------------------------------------
#: JCBB's bounds on the cost of one scan (``docs/design.md``, association: measured with
#: ``python -m bench.bench_association``): more individually compatible pairs than
#: JCBB_MAX_PAIRS go to nearest neighbour, and the search keeps its best hypothesis after
#: JCBB_MAX_NODES branch-and-bound nodes.
JCBB_MAX_PAIRS = 60
JCBB_MAX_NODES = 2000
#: A detection farther than this (chi^2, 2 dof) from every landmark is a new candidate;
#: between the gate and this it is ambiguous and discarded. A detection of a mapped landmark
#: lies beyond it with probability exp(-30/2) = 3e-7 (chi^2 with 2 dof).
NEW_LANDMARK_CHI2 = 30.0


@dataclass(frozen=True)
class AssociationConfig:
    """The ``association.*`` parameters: how a scan's detections are paired with landmarks."""

    gate_chi2: float = param(
        chi2_quantile_even_dof(0.99, 2),
        "Mahalanobis gate (chi^2, 2 dof) to associate a detection with a landmark",
        min=0.1, max=1e4)
    #: not parameters: JCBB leaves out a pairing the scan does not decide (another compatible
    #: landmark could take the detection's place with the hypothesis still jointly
    #: compatible: one detection, two landmarks in its gate), counted ambiguous, since an EKF
    #: never takes a pairing back (docs/design.md, association); the new-landmark threshold
    #: and the cost bounds above (tests and benchmarks set others)
    unique: bool = True
    #: one-to-one association per scan: 'jcbb' (joint compatibility branch and bound: the
    #: largest set of pairings whose joint NIS passes chi^2(2k) at the gate's confidence;
    #: nearest neighbour beyond jcbb_max_pairs) or 'nn' (nearest neighbour, individual gates:
    #: the reference the tests and bench.bench_association compare it with)
    method: str = "jcbb"
    new_landmark_chi2: float = NEW_LANDMARK_CHI2
    jcbb_max_pairs: int = JCBB_MAX_PAIRS
    jcbb_max_nodes: int = JCBB_MAX_NODES

    def __post_init__(self) -> None:
        validate_fields(self)
        if self.method not in ("jcbb", "nn"):
            raise ConfigError("association.method", f"{self.method!r}: 'jcbb' or 'nn'")
        if self.new_landmark_chi2 <= self.gate_chi2:
            raise ConfigError("gate_chi2", f"{self.gate_chi2} must be below new_landmark_chi2 "
                              f"{self.new_landmark_chi2} (a detection beyond it is a new "
                              "landmark)")


class PairModel(Protocol):
    """The stacked innovations of (detection, landmark) pairs an estimator builds."""

    @property
    def nu(self) -> FloatArray: ...  # (2M,) innovations, bearings wrapped

    @property
    def S(self) -> FloatArray: ...  # (2M, 2M) their joint covariance

    def joint_nis(self) -> float:
        """``νᵀ S⁻¹ ν`` (inf if S is not positive definite)."""
        ...


def associate_scan(z: FloatArray, zhat: FloatArray, S: FloatArray,
                   pair_model: Callable[[IntArray], PairModel], p: AssociationConfig,
                   model_nn_matches: bool = False) -> tuple[Association, PairModel | None]:
    """Pair (m, 2) detections ``z`` with n landmarks predicted at ``zhat`` (n, 2) with
    marginal innovation covariances ``S`` (n, 2, 2): the one association path of the EKF,
    the compressed EKF and the localizer.

    ``jcbb``: JCBB over the individually compatible pairs (d² below the gate), whose joint
    model ``pair_model(pairs)`` the estimator builds; a perfect matching that is jointly
    compatible as a whole is JCBB's answer without a search. With more than
    ``jcbb_max_pairs`` pairs, or ``nn``, Mahalanobis nearest neighbour (``nn_fallback``
    when JCBB was asked for). Returns the association and the pair model it was decided
    on (JCBB: of all compatible pairs; nearest neighbour: of its matches if
    ``model_nn_matches``, else None), for the estimator's update.
    """
    n = zhat.shape[0]
    if n == 0:
        return associate_nearest_neighbour(np.zeros((z.shape[0], 0)), p.gate_chi2,
                                           p.new_landmark_chi2), None
    d2 = mahalanobis_table(z, zhat, S)
    pairs = compatible_pairs(d2, p.gate_chi2) if p.method == "jcbb" else None
    if pairs is None or pairs.shape[0] > p.jcbb_max_pairs:
        nn = associate_nearest_neighbour(d2, p.gate_chi2, p.new_landmark_chi2)
        if pairs is not None:
            nn = replace(nn, method="nn_fallback")
        if not (nn.matches and model_nn_matches):
            return nn, None
        return nn, pair_model(np.array(nn.matches, dtype=np.intp))
    if not pairs.shape[0]:
        return associate_joint(d2, pairs, np.zeros((0, 2)), np.zeros((0, 0)), p.gate_chi2,
                               p.new_landmark_chi2, p.jcbb_max_nodes), None
    model = pair_model(pairs)
    M = pairs.shape[0]
    nu = model.nu.reshape(-1, 2)
    if (len(set(pairs[:, 0].tolist())) == M and len(set(pairs[:, 1].tolist())) == M
            and model.joint_nis() <= chi2_quantile_even_dof(gate_probability(p.gate_chi2),
                                                            2 * M)):
        return associate_joint(d2, pairs, nu, model.S, p.gate_chi2, p.new_landmark_chi2,
                               p.jcbb_max_nodes, chosen=list(range(M))), model
    return associate_joint(d2, pairs, nu, model.S, p.gate_chi2, p.new_landmark_chi2, p.jcbb_max_nodes,
                           unique=p.unique), model


# --- visibility -------------------------------------------------------------------------
def predicted_visible(zhat: FloatArray, max_range_m: float, half_fov_rad: float,
                      occlusion_radius_m: float, min_range_m: float = 0.0
                      ) -> npt.NDArray[np.bool_]:
    """Which landmarks the sensor should see: in range, in the field of view, not occluded.

    ``zhat`` (n, 2) are predicted (range, bearing); in range is ``min_range_m ≤ r ≤
    max_range_m``. Landmark j is occluded if a nearer landmark i (any range) overlaps it
    in bearing: ``|b_i − b_j| < asin(ρ/r_i) + asin(ρ/r_j)`` with ``ρ =
    occlusion_radius_m`` (discs of radius ρ around both, seen from the sensor).
    """
    kc = kernels.compiled()
    if kc is not None:
        return kc.visible(np.ascontiguousarray(zhat, dtype=float),  # type: ignore[no-any-return]
                          max_range_m, half_fov_rad, occlusion_radius_m, min_range_m)
    r, b = zhat[:, 0], zhat[:, 1]
    vis = (r <= max_range_m) & (np.abs(b) <= half_fov_rad)
    cand = np.flatnonzero(vis)
    if cand.size > 1 and occlusion_radius_m > 0.0:
        rc, bc = r[cand], b[cand]
        half = np.arcsin(np.minimum(1.0, occlusion_radius_m / rc))
        db = np.abs(np.remainder(bc[:, None] - bc[None, :] + math.pi, 2.0 * math.pi) - math.pi)
        hides = (rc[:, None] < rc[None, :]) & (db < half[:, None] + half[None, :])
        vis[cand[hides.any(axis=0)]] = False
    if min_range_m > 0.0:
        vis &= r >= min_range_m
    return vis
