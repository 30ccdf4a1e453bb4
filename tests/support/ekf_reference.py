"""The estimator's per-scan code as it was before the compiled kernels (issue 25): the
numpy kernels (``agv_slam.kernels.IMPLEMENTATION = "pure"``) plus the former versions of
the few functions whose pure-Python code changed with them (association.associate_joint,
and the compressed EKF's active-filter predict / update_pairs, which recomputed the robot
block and the whitened terms for the accumulators: here wrappers of EkfSlam.predict /
update_pairs that do so while a step listener is on, EkfSlam's own code otherwise).
:func:`reference` patches them in; the equivalence test (agv_slam/test/test_ekf_kernels.py)
runs the same inputs through it and through the current code.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from contextlib import AbstractContextManager, contextmanager
from typing import Any

import numpy as np

from agv_slam import association, cekf, kernels
from agv_slam.association import Association, IntArray, ambiguous_pairings, gate_probability
from agv_slam.ekf import EkfSlam
from agv_slam.gaussian_update import PairSystem
from agv_slam.motion_model import CalibratedBlock

FloatArray = Any


def associate_joint(d2: FloatArray, pairs: IntArray, nu: FloatArray, S_pairs: FloatArray,
                    gate: float, new_threshold: float, max_nodes: int,
                    chosen: list[int] | None = None, unique: bool = False) -> Association:
    """association.associate_joint before issue 25."""
    m, n = d2.shape
    nodes, capped = 0, False
    if chosen is None:
        chosen, _nis, nodes, capped = association.joint_compatibility_bb(
            pairs, nu, S_pairs, gate_probability(gate), max_nodes)
    chosen = sorted(chosen, key=lambda p: int(pairs[p, 0]))
    undecided: set[int] = set()
    if unique:
        amb = ambiguous_pairings(pairs, nu, S_pairs, chosen, gate_probability(gate))
        undecided = {int(pairs[p, 0]) for p in amb}
        chosen = [p for p in chosen if p not in set(amb)]
    matches = tuple((int(pairs[p, 0]), int(pairs[p, 1])) for p in chosen)
    paired = {i for i, _ in matches}
    compatible = set(pairs[:, 0].tolist())
    rejected = tuple(sorted(compatible - paired - undecided))
    d_best = d2.min(axis=1) if n else np.full(m, np.inf)
    rest = [i for i in range(m) if i not in compatible]
    new = tuple(i for i in rest if d_best[i] > new_threshold)
    ambiguous = tuple(sorted([i for i in rest if d_best[i] <= new_threshold] + list(undecided)))
    return Association(matches, new, ambiguous, rejected,
                       "jcbb_capped" if capped else "jcbb", nodes, tuple(chosen))


#: EkfSlam's own predict and update_pairs (the reference's wrap them while a listener is on).
_PREDICT = EkfSlam.predict
_UPDATE_PAIRS = EkfSlam.update_pairs


def _unheard(ekf: EkfSlam) -> AbstractContextManager[None]:
    """``ekf`` without its step listener for the block (the reference tells it itself)."""
    return _patched((ekf, "_listener", None))


def _predict(self: EkfSlam, d_phi_r: float, d_phi_l: float) -> None:
    """The compressed EKF's active-filter prediction before issue 25 (the robot block
    predicted twice: once for the accumulators, once by EkfSlam.predict)."""
    listener = self._listener
    if listener is None:
        _PREDICT(self, d_phi_r, d_phi_l)
        return
    if self.state.offset == 3:
        _, a02, a12 = self.motion.plain(self.robot_block(), d_phi_r, d_phi_l)  # type: ignore[arg-type]
        with _unheard(self):
            _PREDICT(self, d_phi_r, d_phi_l)
        listener.predicted_pose(a02, a12)
        return
    F = self.motion.calibrated(CalibratedBlock(self.state.xbuf[:6].copy(), self.state.Pbuf[:6, :6].copy()),
                                 d_phi_r, d_phi_l)[1]
    with _unheard(self):
        _PREDICT(self, d_phi_r, d_phi_l)
    listener.predicted_calibrated(F)


def _update_pairs(self: EkfSlam, system: PairSystem, rows: Iterable[int] | None = None,
                  joint_probability: float | None = None
                  ) -> tuple[tuple[int, ...], tuple[float, ...]]:
    """The active filter's update_pairs before issue 25 (the whitened system and
    ``Fᵀ = L⁻¹ H P`` recomputed for the accumulators)."""
    listener = self._listener
    if listener is None:
        return _UPDATE_PAIRS(self, system, rows, joint_probability)
    with _unheard(self):
        kept, nis = _UPDATE_PAIRS(self, system, rows, joint_probability)
    if kept:
        _, HP, _, Linv, w = system.whitened(list(kept))
        r2 = (2 * np.asarray(kept, dtype=np.intp)[:, None] + cekf._PAIR).reshape(-1)
        listener.updated(system.cols, system.H[r2], HP, Linv, w, Linv @ HP)
    return kept, nis


@contextmanager
def _patched(*patches: tuple[object, str, object]) -> Iterator[None]:
    """``setattr(owner, name, value)`` of each patch for the block, then the former values."""
    saved = [(owner, name, getattr(owner, name)) for owner, name, _ in patches]
    try:
        for owner, name, value in patches:
            setattr(owner, name, value)
        yield
    finally:
        for owner, name, value in reversed(saved):
            setattr(owner, name, value)


def reference() -> AbstractContextManager[None]:
    """The code before issue 25, for the duration of the block."""
    return _patched((kernels, "IMPLEMENTATION", "pure"),
                    (association, "associate_joint", associate_joint),
                    (EkfSlam, "predict", _predict),
                    (EkfSlam, "update_pairs", _update_pairs))


def implementation(name: str) -> AbstractContextManager[None]:
    """The current code with the kernels ``name`` ("compiled" or "pure")."""
    return _patched((kernels, "IMPLEMENTATION", name))
