"""What an :class:`agv_slam.ekf.EkfSlam` tells an observer of its linear steps: the terms of
each prediction, update and structural change it has already computed, so that the observer
can follow the state's evolution without recomputing them.

The compressed EKF's accumulators (:class:`agv_slam.cekf.CekfAccumulators`) are the one
implementation: Φ, Ψ, θ of Guivant & Nebot follow from exactly these terms. Pure typing, no
numpy work. Design notes: ``docs/design.md`` (agv_slam/agv_slam/cekf.py).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]


class StepListener(Protocol):
    """Called by an :class:`~agv_slam.ekf.EkfSlam` after each step that changes its state.

    Every call comes after the filter's state has changed; the arguments are the step's own
    terms (the listener must not modify them). Layout: ``o`` robot columns (3, or 6 with
    ``noise.calibrate_odometry``), then two per landmark, ``d = o + 2 n``.
    """

    def predicted_pose(self, a02: float, a12: float) -> None:
        """A prediction of the plain layout: the robot rows of P moved by ``A_x``, whose
        only non-trivial entries are ``A_x[0, 2] = a02`` and ``A_x[1, 2] = a12``."""
        ...

    def predicted_calibrated(self, F: FloatArray) -> None:
        """A prediction of the calibrated layout: ``P_vL ← F P_vL`` with ``F`` the 3 × 6
        rows ``[A_x | B]`` (the scale rows are unchanged)."""
        ...

    def updated(self, cols: IntArray, H: FloatArray, HP: FloatArray, Linv: FloatArray,
                w: FloatArray, Ft: FloatArray) -> None:
        """A Gaussian update applied: ``H`` (q × |cols|) the Jacobian on the state columns
        ``cols`` (zero elsewhere), ``HP`` = H P (q × d), ``Linv`` = L⁻¹ with S = L Lᵀ,
        ``w`` = L⁻¹ ν and ``Ft`` = L⁻¹ H P (q × d), all at the prior."""
        ...

    def landmark_added(self, G_R: FloatArray) -> None:
        """A landmark appended (the last two columns): ``G_R`` (2 × 3) its Jacobian with
        respect to the robot pose (X, Y, θ)."""
        ...

    def landmarks_removed(self, drop: list[int]) -> None:
        """The landmarks ``drop`` (sorted, distinct, indices before the removal) left the
        state; the others kept their order."""
        ...
