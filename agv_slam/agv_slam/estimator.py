"""The estimator interface: what :class:`agv_slam.slam_pipeline.SlamPipeline`, ``ekf_slam``
and ``slam_offline`` use of a SLAM or localization back end, and the one place that picks
the back end from the configuration.

Implemented by :class:`agv_slam.ekf.EkfSlam` (the paper's EKF-SLAM), the compressed EKF
(:class:`agv_slam.cekf.CompressedEkf`), the fixed-lag smoother
(:class:`agv_slam.smoother.SmootherSlam`) and :class:`agv_slam.localization.Localizer` (the
map fixed). The pipeline sees only this Protocol: what differs between back ends is a
property of it (``estimates_map``, ``localized``), never a type test.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np
import numpy.typing as npt

from agv_slam.map_file import LandmarkMap
from agv_slam.motion_model import Block
from agv_slam.slam_config import SlamConfig

if TYPE_CHECKING:
    from agv_slam.cekf import CompressedEkf
    from agv_slam.ekf import EkfSlam
    from agv_slam.localization import Localizer
    from agv_slam.map_maintenance import ObservationReport
    from agv_slam.smoother import SmootherSlam

FloatArray = npt.NDArray[np.float64]


class Estimator(Protocol):
    """A landmark-based pose estimator driven by wheel increments and detection sets."""

    @property
    def config(self) -> SlamConfig: ...

    def set_config(self, config: SlamConfig) -> None:
        """Apply changed live parameters; the state is kept."""
        ...

    # --- what kind of estimate it is -------------------------------------------------------
    @property
    def estimates_map(self) -> bool:
        """True when the landmarks are estimated (SLAM), False when the map is fixed."""
        ...

    @property
    def localized(self) -> bool:
        """False while the pose is unknown (a relocalization pending)."""
        ...

    @property
    def relocalizations(self) -> int:
        """Poses found by global relocalization so far."""
        ...

    @property
    def relocalization_time(self) -> tuple[int, float] | None:
        """(scans, seconds of stamps) the last relocalization took (None: none yet)."""
        ...

    # --- the filter steps --------------------------------------------------------------------
    def predict(self, d_phi_r: float, d_phi_l: float) -> None:
        """Eq. (7): move the estimate by wheel-angle increments (right, left) [rad]."""
        ...

    def observe(self, z: npt.ArrayLike, stamp_s: float, allow_new: bool = True
                ) -> ObservationReport:
        """Eq. (8): associate and apply (m, 2) (range [m], bearing [rad]) detections of the
        scan stamped ``stamp_s`` [s]; ``allow_new`` False freezes the map."""
        ...

    def robot_block(self) -> Block:
        """The robot's state and covariance block (the pipeline propagates copies of it)."""
        ...

    def predict_block(self, b: Block, d_phi_r: float, d_phi_l: float) -> Block:
        """``b`` moved by the increments with this estimator's motion model (Eq. 7)."""
        ...

    # --- the estimate --------------------------------------------------------------------------
    @property
    def n_landmarks(self) -> int: ...

    def pose(self) -> FloatArray:
        """(X [m], Y [m], θ [rad]) in the map (a copy)."""
        ...

    def pose_covariance(self) -> FloatArray:
        """3×3 covariance of :meth:`pose` (a copy)."""
        ...

    def landmarks(self) -> FloatArray:
        """(n, 2) landmark positions in the map (a copy)."""
        ...

    def landmark_covariances(self) -> FloatArray:
        """(n, 2, 2) marginal covariances of :meth:`landmarks`."""
        ...

    def odometry_scales(self) -> FloatArray | None:
        """Estimated (k_L, k_R, k_s) scale factors (None without calibration)."""
        ...

    def odometry_scale_sigmas(self) -> FloatArray | None: ...

    def map_snapshot(self, stamp_ns: int, pose: FloatArray | None) -> LandmarkMap:
        """The map as saved (landmarks, their joint covariance, the parameters), with the
        robot's ``pose``."""
        ...

    # --- changing the state ----------------------------------------------------------------
    def reset(self, pose: npt.ArrayLike | None = None,
              covariance: npt.ArrayLike | None = None) -> None:
        """Start over at ``pose`` (default: the ``initial_*`` parameters); a SLAM map is
        emptied, a fixed one kept."""
        ...

    def load_map(self, landmark_map: LandmarkMap) -> None:
        """Start from ``landmark_map`` (uncorrelated with the robot)."""
        ...

    def set_pose(self, pose: npt.ArrayLike, covariance: npt.ArrayLike) -> bool:
        """Take a trusted pose (``/initialpose``); False if this estimator refuses one (a SLAM
        map is anchored to the robot's estimate: moving one would tear the other)."""
        ...

    def reseat_robot(self, pose: npt.ArrayLike, covariance: npt.ArrayLike) -> None:
        """Put the robot at ``pose``, uncorrelated with the map, which is kept (recovery)."""
        ...


def make_estimator(config: SlamConfig, start_map: LandmarkMap | None) -> Estimator:
    """The back end ``config`` asks for: a localizer on ``start_map`` (``mode:
    localization``), the compressed EKF (``estimator: compressed_ekf``), the GTSAM smoother
    (``estimator: smoother``) or the paper's EKF-SLAM."""
    from agv_slam.cekf import AreaConfig, CompressedEkf
    from agv_slam.ekf import EkfSlam, SlamError
    from agv_slam.localization import Localizer

    if config.mode == "localization":
        if start_map is None:
            raise SlamError("localization mode without a map")
        return Localizer(config, start_map)
    if config.estimator == "compressed_ekf":
        area, far = config.compressed, config.landmarks.max_range_m
        return CompressedEkf(config, AreaConfig(area.reach_m(far), area.switch_distance_m,
                                                area.active_radius_m(far)))
    if config.estimator == "smoother":
        from agv_slam.smoother import SmootherSlam  # gtsam is imported only when asked for

        return SmootherSlam(config)
    return EkfSlam(config)


if TYPE_CHECKING:  # static conformance (mypy in make lint): each back end is an Estimator
    def _conformance(e: EkfSlam, c: CompressedEkf, loc: Localizer, s: SmootherSlam
                     ) -> tuple[Estimator, Estimator, Estimator, Estimator]:
        return e, c, loc, s
