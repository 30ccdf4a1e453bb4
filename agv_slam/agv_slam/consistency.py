"""Consistency and load monitor of the EKF: pure Python, no rclpy.

Design notes: ``docs/design.md`` (consistency.py).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from agv_msgs_py.conventions import DiagnosticLevel
from agv_slam.chi2 import chi2_quantile
from agv_slam.landmark_evidence import LandmarksConfig, OnMapEvidence


@dataclass(frozen=True)
class Health:
    """The monitor's verdict: a level, the cause (``""`` when OK) and the figures."""

    level: DiagnosticLevel
    cause: str
    message: str
    nis_mean: float  # mean NIS over the window (2 for a consistent filter; nan: too few)
    nis_bound: float  # mean NIS above which the window is inconsistent
    late_share: float  # share of the window's detections that were dropped as late


class ConsistencyMonitor:
    """Windowed NIS test, lost test and late-detection share (see docs/design.md)."""

    def __init__(self, window: int = 50, min_updates: int = 20, probability: float = 0.999,
                 lost_trace_m2: float = 1.0, late_share: float = 0.2,
                 landmarks: LandmarksConfig | None = None,
                 look_interval_s: float | None = None) -> None:
        self.window = window
        self.min_updates = min_updates
        self.probability = probability
        self.lost_trace_m2 = lost_trace_m2
        self.late_share_limit = late_share
        self._nis: deque[float] = deque(maxlen=window)
        self._late: deque[bool] = deque(maxlen=window)
        #: the match test: log-odds that the estimate is on its map (landmark evidence)
        self.landmarks = landmarks or LandmarksConfig()  # the detection profile
        self.on_map = OnMapEvidence(self.landmarks, look_interval_s)
        self._starved: str | None = None  # latched match starvation (lost)
        self._trace = 0.0
        self._bounds: dict[int, float] = {}
        self._solver: str | None = None  # the last detection set's optimizer failure

    @property
    def starved(self) -> bool:
        """True while match starvation (``lost``) is latched."""
        return self._starved is not None

    def clear(self) -> None:
        self._nis.clear()
        self._late.clear()
        self.on_map.reset()
        self._starved = None
        self._trace = 0.0
        self._solver = None

    def on_matches(self, predicted_visible: int, matched: int, evidence: float,
                   stamp_s: float, detections: int = 1) -> None:
        """One applied detection set at ``stamp_s`` [s]: the established landmarks it
        predicted visible, how many of them it matched, and their map evidence
        (:meth:`agv_slam.landmark_evidence.EvidenceModel.map_match_evidence`).

        The on-map log-odds (:class:`agv_slam.landmark_evidence.OnMapEvidence`) at its lost
        threshold latches ``lost`` until :meth:`clear` (a relocalization or a reset): the
        landmarks a lost filter maps meanwhile would match and make it look healthy again. A
        set of no ``detections`` at all is no evidence either way and is not counted: a lost
        filter sees rods where its map has none, a laser that a person or an unmapped box
        blinds sees nothing."""
        if detections <= 0 or self._starved is not None:
            return
        if self.on_map.add(evidence, stamp_s):
            self._starved = (
                f"on-map log-odds {self.on_map.log_odds:.1f} at or below "
                f"{self.on_map.lost_log_odds:g} ({matched} of the {predicted_visible} "
                "established landmarks predicted visible in the last detection set matched): "
                "the map is not where the filter thinks it is")

    def on_updates(self, nis: tuple[float, ...] | list[float]) -> None:
        """NIS values of the updates of one applied detection set."""
        self._nis.extend(float(v) for v in nis if math.isfinite(v))
        self._late.append(False)

    def on_solver(self, failures: int) -> None:
        """Optimizer failures of the last applied detection set (``estimator: smoother``:
        the estimate fell back to the last good one): ERROR until a set is applied again."""
        self._solver = (f"{failures} optimizer failure(s) in the last detection set: the "
                        "estimate fell back to the last good one") if failures else None

    def on_late(self) -> None:
        """A detection set was dropped as late."""
        self._late.append(True)

    def on_pose_covariance(self, trace_xy_m2: float) -> None:
        self._trace = trace_xy_m2

    def _mean_bound(self, n: int) -> float:
        if n not in self._bounds:
            self._bounds[n] = chi2_quantile(self.probability, 2 * n) / n
        return self._bounds[n]

    def health(self) -> Health:
        """The current verdict."""
        n = len(self._nis)
        mean = sum(self._nis) / n if n else math.nan
        bound = self._mean_bound(n) if n >= self.min_updates else math.inf
        late = sum(self._late) / len(self._late) if self._late else 0.0
        if not math.isfinite(self._trace) or self._trace > self.lost_trace_m2:
            return Health(DiagnosticLevel.ERROR, "lost", f"position covariance trace {self._trace:.3g} m^2 "
                          f"above {self.lost_trace_m2:g} m^2", mean, bound, late)
        if self._starved is not None:
            return Health(DiagnosticLevel.ERROR, "lost", self._starved, mean, bound, late)
        if self._solver is not None:
            return Health(DiagnosticLevel.ERROR, "solver", self._solver, mean, bound, late)
        if n >= self.min_updates and mean > bound:
            return Health(DiagnosticLevel.ERROR, "inconsistent",
                          f"mean NIS {mean:.2f} of the last {n} updates above its "
                          f"{self.probability:g} bound {bound:.2f} (2 when consistent)",
                          mean, bound, late)
        if len(self._late) >= self.min_updates and late > self.late_share_limit:
            return Health(DiagnosticLevel.WARN, "overload",
                          f"{100 * late:.0f} % of the last {len(self._late)} detections "
                          "arrived too late to be applied: cannot keep up", mean, bound, late)
        return Health(DiagnosticLevel.OK, "", "ok", mean, bound, late)
