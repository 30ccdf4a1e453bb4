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
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from agv_msgs_py.geometry import wrap_angle
from agv_slam.chi2 import chi2_quantile_even_dof

FloatArray = npt.NDArray[np.float64]
#: Offsets of a landmark's two state columns.
_PAIR = np.array((0, 1), dtype=np.intp)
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
