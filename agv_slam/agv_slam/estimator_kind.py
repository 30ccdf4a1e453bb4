"""The kind properties a SLAM back end gives the estimator interface
(:class:`agv_slam.estimator.Estimator`); no numpy, no rclpy."""

from __future__ import annotations


class MappingKind:
    """The kind of a SLAM back end, as :class:`Estimator` asks it: it estimates the map, is
    localized by definition (its map is built around its own pose) and relocalizes only
    through the pipeline's recovery (:class:`agv_slam.slam_pipeline.SlamPipeline`), never by
    itself. :class:`~agv_slam.ekf.EkfSlam`, :class:`~agv_slam.cekf.CompressedEkf` and
    :class:`~agv_slam.smoother.SmootherSlam` are of this kind; the localizer is not."""

    @property
    def estimates_map(self) -> bool:
        return True

    @property
    def localized(self) -> bool:
        return True

    @property
    def relocalizations(self) -> int:
        return 0

    @property
    def relocalization_time(self) -> tuple[int, float] | None:
        return None
