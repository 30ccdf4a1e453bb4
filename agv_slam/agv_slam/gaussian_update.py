"""The Gaussian update of the EKF (Eq. 8 applied): stacked pairs, the joint gate and the
covariance downdate in its plain and Joseph forms, on a state held in preallocated buffers.

Pure numpy. With ``S = L Lᵀ`` (Cholesky), ``w = L⁻¹ ν`` and ``Fᵀ = L⁻¹ H P``:
``K = F L⁻¹``, ``x += F w`` and ``P ← P − F Fᵀ``; the Joseph form adds ``E Eᵀ`` with
``E = (K S − P Hᵀ) L⁻ᵀ``, which equals ``(I − KH) P (I − KH)ᵀ + K R Kᵀ`` exactly. Both are
symmetric products (BLAS syrk), so ``P`` stays exactly symmetric. Design notes:
``docs/design.md`` (## Estimation).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np
import numpy.typing as npt

from agv_msgs_py.geometry import wrap_angle, wrap_angles
from agv_slam import kernels
from agv_slam.chi2 import chi2_quantile_even_dof
from agv_slam.errors import SlamError
from agv_slam.observation_model import MIN_RANGE_M

if TYPE_CHECKING:
    from agv_slam.ekf_state import EkfState
    from agv_slam.step_listener import StepListener

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
#: Offsets of a landmark's two state columns; the robot's columns.
_PAIR = np.array((0, 1), dtype=np.intp)
_ROBOT = np.array((0, 1, 2), dtype=np.intp)
#: The whitened system of some pairs: S, H P, ν, L⁻¹, w.
Whitened = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]


@dataclass(frozen=True)
class PairSystem:
    """Stacked observation model of (detection, landmark) pairs (:meth:`agv_slam.ekf.EkfSlam.pair_system`)."""

    pairs: npt.NDArray[np.intp]  # (M, 2) detection, landmark
    cols: npt.NDArray[np.intp]  # state columns the stacked Jacobian touches
    H: FloatArray  # (2M, cols.size)
    HP: FloatArray  # (2M, d) = H P (the full stacked Jacobian times P)
    nu: FloatArray  # (2M,) innovations, bearings wrapped
    S: FloatArray  # (2M, 2M) joint innovation covariance (R on the diagonal blocks)
    _all: list[tuple[FloatArray, FloatArray]] = field(default_factory=list, repr=False)

    def whitened(self, rows: list[int]
                 ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """``S``, ``H P``, ``ν`` of the pairs ``rows``, ``L⁻¹`` (S = L Lᵀ) and ``w = L⁻¹ ν``
        (those of all pairs computed once). Raises ``np.linalg.LinAlgError`` if S is not
        positive definite."""
        if rows == list(range(self.pairs.shape[0])):
            if not self._all:
                Linv = np.linalg.inv(np.linalg.cholesky(self.S))
                self._all.append((Linv, Linv @ self.nu))
            Linv, w = self._all[0]
            return self.S, self.HP, self.nu, Linv, w
        r2 = (2 * np.asarray(rows, dtype=np.intp)[:, None] + _PAIR).reshape(-1)
        S, nu = self.S[np.ix_(r2, r2)], self.nu[r2]
        Linv = np.linalg.inv(np.linalg.cholesky(S))
        return S, self.HP[r2], nu, Linv, Linv @ nu

    def joint_nis(self) -> float:
        """``νᵀ S⁻¹ ν`` of all the pairs (inf if S is not positive definite)."""
        try:
            w = self.whitened(list(range(self.pairs.shape[0])))[4]
        except np.linalg.LinAlgError:
            return math.inf
        return float(w @ w)

    def is_perfect_matching(self) -> bool:
        """Every detection and every landmark in at most one pair."""
        M = self.pairs.shape[0]
        return (len(set(self.pairs[:, 0].tolist())) == M
                and len(set(self.pairs[:, 1].tolist())) == M)


class Whitenable(Protocol):
    """Stacked pairs that give the whitened system of any subset of them."""

    def whitened(self, rows: list[int]) -> Whitened: ...


def jointly_gated(system: Whitenable, rows: list[int], joint_probability: float | None
                  ) -> tuple[list[int], Whitened] | None:
    """The pairs ``rows`` of ``system`` whose joint NIS ``|w|²`` is below the χ²(2k)
    quantile of ``joint_probability`` (None: no gate): while it is not, the pair with the
    largest individual NIS is dropped. Returns the pairs kept and their whitened system, or
    None if none is left. Raises ``np.linalg.LinAlgError`` if S is not positive definite."""
    keep = list(rows)
    while keep:
        k = len(keep)
        S, HP, nu, Linv, w = system.whitened(keep)
        if joint_probability is None or float(w @ w) <= chi2_quantile_even_dof(
                joint_probability, 2 * k):
            return keep, (S, HP, nu, Linv, w)
        t = np.arange(k)
        blocks = S.reshape(k, 2, k, 2)[t, :, t, :]  # (k, 2, 2) individual S
        nu2 = nu.reshape(k, 2)
        individual = np.einsum("ki,ki->k", nu2, np.linalg.solve(blocks, nu2[..., None])[..., 0])
        del keep[int(np.argmax(individual))]
    return None


def apply_whitened(x: FloatArray, P: FloatArray, scratch: FloatArray, d: int, HP: FloatArray,
                   S: FloatArray, Linv: FloatArray, w: FloatArray, joseph: bool) -> FloatArray:
    """``x += K ν`` and ``P ← P − F Fᵀ`` (+ ``E Eᵀ`` with ``joseph``), ``Fᵀ = L⁻¹ H P``,
    in place on the first ``d`` entries of the buffers ``x``, ``P`` (``scratch``: a buffer
    of at least d² floats); the heading (entry 2) is wrapped. Returns ``Fᵀ`` (the
    compressed EKF's accumulators reuse it).

    ``H P`` is q × d, from the few rows of P the sparse H touches: one symmetric rank-q
    product over P (q = rows of H).
    """
    Ft = Linv @ HP
    x[:d] += w @ Ft
    x[2] = wrap_angle(float(x[2]))
    buf = scratch.reshape(-1)[: d * d].reshape(d, d)  # contiguous d × d
    # np.dot of a matrix's transpose with itself is BLAS syrk: one triangle computed
    # and mirrored, so F Fᵀ (and P) stays exactly symmetric (a rank-q gemm is not).
    if joseph:
        Et = Linv @ (S @ (Linv.T @ Ft) - HP)  # Eᵀ = L⁻¹ (S Kᵀ − H P)
        np.dot(Et.T, Et, out=buf)
        P[:d, :d] += buf
    np.dot(Ft.T, Ft, out=buf)
    P[:d, :d] -= buf
    return Ft


@dataclass(frozen=True)
class UpdateTerms:
    """The terms of one applied update (what :class:`agv_slam.step_listener.StepListener`
    is told): state columns of ``H``, ``H``, ``H P`` (q × d), ``L⁻¹``, ``w`` and ``Fᵀ``."""

    cols: IntArray
    H: FloatArray
    HP: FloatArray
    Linv: FloatArray
    w: FloatArray
    Ft: FloatArray


def range_bearing_update(x: FloatArray, P: FloatArray, scratch: FloatArray, d: int, a: int,
                         z: tuple[float, float], mount: tuple[float, float, float],
                         noise_var: tuple[float, float], gate: float, joseph: bool,
                         landmark: int = -1) -> tuple[float, UpdateTerms | None]:
    """One range-bearing observation ``z`` (range [m], bearing [rad]) of the landmark at
    state columns ``a, a + 1`` (Eq. 8, the laser at ``mount`` in base_link; ``noise_var``:
    range and bearing variances), applied in place to the first ``d`` entries of ``x`` and
    ``P`` if its NIS at the estimate is within ``gate``. Returns the NIS and the update's
    terms (None: not applied). ``landmark`` names it in errors.

    ``H`` has five non-zero columns (robot X, Y, θ and the landmark), so ``H P`` is the 2×5
    ``H`` times five rows of ``P`` (O(n)). With ``S = L Lᵀ`` (2×2 Cholesky) and
    ``Fᵀ = L⁻¹ H P``: ``K = F L⁻¹`` and the covariance downdate ``P ← P − F Fᵀ``; the
    Joseph form adds ``E Eᵀ`` with ``E = (K S − PHᵀ) L⁻ᵀ``, which equals
    ``(I − KH) P (I − KH)ᵀ + K R Kᵀ`` exactly. Both are symmetric rank-2 products, so ``P``
    stays exactly symmetric without a symmetrization pass. ``scratch``: rows of at least
    ``d`` floats, ``d`` of them.
    """
    z_r, z_b = z
    X, Y, th = x[:3].tolist()
    lx, ly = x[a:a + 2].tolist()
    ct, st = math.cos(th), math.sin(th)
    mx, my, myaw = mount
    dx = lx - (X + ct * mx - st * my)  # landmark − laser position, in the map
    dy = ly - (Y + st * mx + ct * my)
    dsx, dsy = -(st * mx + ct * my), ct * mx - st * my  # ∂(laser position)/∂θ
    q = dx * dx + dy * dy
    rng = math.sqrt(q)
    if rng < MIN_RANGE_M:
        raise SlamError("landmark coincides with the laser", landmark=landmark, range_m=rng)
    h00, h01, h10, h11 = dx / rng, dy / rng, -dy / q, dx / q  # H_L
    t0 = -(h00 * dsx + h01 * dsy)  # H_R = [−H_L | (t0, t1)]
    t1 = -(h10 * dsx + h11 * dsy) - 1.0
    cols = [0, 1, 2, a, a + 1]
    H = np.array(((-h00, -h01, t0, h00, h01), (-h10, -h11, t1, h10, h11)))
    rows = P[:d]  # whole buffer rows: contiguous, zero beyond column d
    HP = H @ rows.take(cols, axis=0)  # (2, size) = (P Hᵀ)ᵀ
    (s00, s01), (s10, s11) = (HP.take(cols, axis=1) @ H.T).tolist()
    s00 += noise_var[0]
    s11 += noise_var[1]
    s01 = 0.5 * (s01 + s10)
    if not (s00 > 0.0 and math.isfinite(s00)):
        raise SlamError("innovation covariance not positive definite", landmark=landmark,
                        S=[[s00, s01], [s01, s11]])
    l11 = math.sqrt(s00)
    l21 = s01 / l11
    l22sq = s11 - l21 * l21
    if not (l22sq > 0.0 and math.isfinite(l22sq)):
        raise SlamError("innovation covariance not positive definite", landmark=landmark,
                        S=[[s00, s01], [s01, s11]])
    l22 = math.sqrt(l22sq)
    nu_r = z_r - rng
    nu_b = wrap_angle(z_b - (math.atan2(dy, dx) - th - myaw))
    w0 = nu_r / l11  # whitened innovation w = L⁻¹ ν: NIS = wᵀw
    w1 = (nu_b - l21 * w0) / l22
    nis = w0 * w0 + w1 * w1
    if not nis <= gate:
        return nis, None
    li = np.array(((1.0 / l11, 0.0), (-l21 / (l11 * l22), 1.0 / l22)))  # L⁻¹
    Ft = li @ HP  # (2, size) = Fᵀ = L⁻¹ H P
    x += np.array((w0, w1)) @ Ft  # K ν = F L⁻¹ ν = F w
    x[2] = wrap_angle(float(x[2]))
    buf = scratch[:d]
    # (contiguous (d, 2) left factor: BLAS is ~1.6x faster than on the transposed view)
    if joseph:
        S = np.array(((s00, s01), (s01, s11)))
        Et = li @ (S @ (li.T @ Ft) - HP)  # Eᵀ = L⁻¹ (S Kᵀ − H P), Kᵀ = L⁻ᵀ Fᵀ
        np.matmul(np.ascontiguousarray(Et[:, :d].T), Et, out=buf)
        rows += buf
    np.matmul(np.ascontiguousarray(Ft[:, :d].T), Ft, out=buf)
    rows -= buf
    return nis, UpdateTerms(np.array(cols, dtype=np.intp), H, HP[:, :d], li,
                            np.array((w0, w1)), Ft[:, :d])


def stacked_pair_system(P: FloatArray, d: int, offset: int, z: FloatArray, pairs: IntArray,
                        zhat: FloatArray, HR: FloatArray, HL: FloatArray,
                        noise_var: tuple[float, float],
                        patterns: dict[tuple[int, float, float], tuple[IntArray, IntArray,
                                                                       FloatArray]]
                        ) -> PairSystem:
    """The stacked observation model of (detection, landmark) pairs at the estimate.

    ``zhat``, ``HR``, ``HL``: the predicted observations and Jacobians of all landmarks,
    whose columns start at ``offset`` of the state (``P``'s first ``d`` entries). For M
    pairs: ``cols`` — robot X, Y, θ then the two columns of each distinct landmark of the
    pairs —, the stacked Jacobian ``H`` (2M × |cols|; every other column of the full one is
    zero), ``ν`` (2M,) = z − h(x̂) with the bearings wrapped, and ``S = H P_cc Hᵀ`` plus R
    (``noise_var``) on the diagonal 2×2 blocks: the joint innovation covariance of any
    subset of pairs with distinct detections (what JCBB and the batched update need).
    ``patterns``: a cache of the stacked index patterns per M.
    """
    kc = kernels.compiled()
    if kc is not None:  # the same H, ν and columns as below; S symmetrized in place
        f64 = np.float64
        cols, H, nu_flat = kc.pair_model(
            np.ascontiguousarray(pairs, dtype=np.intp), np.ascontiguousarray(HR, dtype=f64),
            np.ascontiguousarray(HL, dtype=f64), np.ascontiguousarray(z, dtype=f64),
            np.ascontiguousarray(zhat, dtype=f64), offset)
        HP = H @ P[cols, :d]
        S = HP[:, cols] @ H.T
        kc.symmetrize_r(S, noise_var[0], noise_var[1])
        return PairSystem(pairs, cols, H, HP, nu_flat, S)
    M = pairs.shape[0]
    det, lm = pairs[:, 0], pairs[:, 1]
    if len(set(lm.tolist())) == M:  # distinct landmarks (batched update, most JCBB scans)
        uniq, t = lm, None
    else:
        uniq, t = np.unique(lm, return_inverse=True)
    cols = np.concatenate((_ROBOT, (offset + 2 * uniq[:, None] + _PAIR).reshape(-1)))
    H = np.zeros((2 * M, cols.size))
    H[:, :3] = HR[lm].reshape(2 * M, 3)
    key = (M, noise_var[0], noise_var[1])
    pat = patterns.get(key)
    if pat is None:  # rows and columns of the H_L entries, diag(R) stacked M times
        p = np.repeat(np.arange(M), 4)
        r = np.tile((0, 0, 1, 1), M)
        col = np.tile((0, 1, 0, 1), M)
        pat = (2 * p + r, 3 + 2 * p + col, np.tile(noise_var, M).astype(float))
        patterns[key] = pat
    ri, ci, rdiag = pat
    # H[2p + r, 3 + 2 t_p + c] = HL[lm_p, r, c]
    H[ri, ci if t is None else ci + 2 * np.repeat(t - np.arange(M), 4)] = HL[lm].reshape(-1)
    HP = H @ P[cols, :d]  # (2M, d): the rows of P the update needs
    S = HP[:, cols] @ H.T
    S = 0.5 * (S + S.T)
    S.ravel()[:: 2 * M + 1] += rdiag
    nu = z[det] - zhat[lm]
    nu[:, 1] = np.remainder(nu[:, 1] + math.pi, 2.0 * math.pi) - math.pi  # [−π, π)
    return PairSystem(pairs, cols, H, HP, nu.reshape(-1), S)


def update_pairs(state: EkfState, system: PairSystem, rows: Iterable[int] | None,
                 joint_probability: float | None, joseph: bool,
                 listener: StepListener | None = None
                 ) -> tuple[tuple[int, ...], tuple[float, ...]]:
    """One stacked EKF update of ``state`` with the pairs ``rows`` of ``system`` (default:
    all); ``listener`` is told the update's terms.

    The pairs must have distinct detections and distinct landmarks. ``S = L Lᵀ``,
    ``w = L⁻¹ ν``, ``K = F L⁻¹`` with ``Fᵀ = L⁻¹ H P``: ``x += F w``, ``P ← P − F Fᵀ``
    (Joseph: ``+ E Eᵀ``), all linearized at the estimate the system was built at. With
    ``joint_probability`` the joint NIS ``|w|²`` must be below the χ²(2k) quantile: while
    it is not, the pair with the largest individual NIS is dropped. Returns the pairs
    applied and the NIS of each, ``|w|²`` split per pair (their sum is the joint NIS; for a
    linear model each is the NIS the sequential update in this order would have).
    """
    keep = list(range(system.pairs.shape[0])) if rows is None else list(rows)
    try:
        chosen = jointly_gated(system, keep, joint_probability)
    except np.linalg.LinAlgError as exc:
        raise SlamError("innovation covariance not positive definite",
                        pairs=[tuple(system.pairs[q].tolist()) for q in keep]) from exc
    if chosen is None:
        return (), ()
    keep, (S, HP, _nu, Linv, w) = chosen
    Ft = apply_whitened(state.xbuf, state.Pbuf, state.scratch, state.dim, HP, S, Linv, w, joseph)
    if listener is not None:  # H: the rows of the pairs kept, as HP's
        H = system.H
        if keep != list(range(system.pairs.shape[0])):
            H = H[(2 * np.asarray(keep, dtype=np.intp)[:, None] + _PAIR).reshape(-1)]
        listener.updated(system.cols, H, HP, Linv, w, Ft)
    nis = (w.reshape(-1, 2) ** 2).sum(axis=1)
    return tuple(keep), tuple(nis.tolist())


def batch_pairs(n_landmarks: int, landmarks: npt.ArrayLike, z: npt.ArrayLike
                ) -> tuple[FloatArray, IntArray]:
    """Checked inputs of a batched update: the observations (k, 2), bearings wrapped, and
    the pairs (t, landmarks[t]); raises :class:`SlamError` for an unknown or repeated
    landmark, a count mismatch or a non-finite observation."""
    js = np.asarray(landmarks, dtype=np.intp).reshape(-1)
    zz = np.asarray(z, dtype=float).reshape(-1, 2)
    if js.size != zz.shape[0]:
        raise SlamError("landmarks and observations differ in number",
                        landmarks=js.size, observations=zz.shape[0])
    if js.size and (js.min() < 0 or js.max() >= n_landmarks):
        raise SlamError("no such landmark", landmarks=js.tolist(), n_landmarks=n_landmarks)
    if len(set(js.tolist())) != js.size:
        raise SlamError("a landmark observed twice in one update", landmarks=js.tolist())
    if not np.all(np.isfinite(zz)):
        raise SlamError("non-finite observation", z=zz.tolist())
    zz[:, 1] = wrap_angles(zz[:, 1])
    return zz, np.column_stack([np.arange(js.size), js]).astype(np.intp)


def equate_points(x: FloatArray, P: FloatArray, scratch: FloatArray, d: int, a: int, b: int,
                  joseph: bool) -> tuple[float, UpdateTerms | None]:
    """The exact update ``x[a:a+2] − x[b:b+2] = 0`` (a noise-free linear observation,
    ``H = [I, −I]`` on the two points at state columns ``a`` and ``b``), in place on the
    buffers as :func:`apply_whitened`. Returns its NIS (the two are one point if it is
    χ²(2) distributed) and the update's terms; (0, None) when the difference's covariance
    is singular (the two already perfectly correlated and equal in distribution)."""
    cols = np.array((a, a + 1, b, b + 1), dtype=np.intp)
    H = np.array(((1.0, 0.0, -1.0, 0.0), (0.0, 1.0, 0.0, -1.0)))
    nu = x[b:b + 2] - x[a:a + 2]  # 0 − (x_a − x_b)
    HP = H @ P[cols, :d]
    S = HP[:, cols] @ H.T
    S = 0.5 * (S + S.T)
    try:
        Linv = np.linalg.inv(np.linalg.cholesky(S))
    except np.linalg.LinAlgError:
        return 0.0, None
    w = Linv @ nu
    Ft = apply_whitened(x, P, scratch, d, HP, S, Linv, w, joseph)
    return float(w @ w), UpdateTerms(cols, H, HP, Linv, w, Ft)
