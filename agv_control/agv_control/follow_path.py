"""The life of a ``follow_path`` goal: its progress, and when and how it ends.

Pure bookkeeping beside :class:`agv_control.tracker_core.TrackerCore` (the action server
itself is in ``tracker_node``): a goal's trajectory is tracked by the core like any other;
this module says how far along it is and turns each :class:`TrackerOutput` into the goal's
end, if it ended. The result codes are those of ``agv_interfaces/action/FollowPath``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import numpy.typing as npt

from agv_control.safety import Fault
from agv_control.tracker_core import Status, TrackerOutput
from agv_control.trajectories import PathTrajectory


class GoalCode(IntEnum):
    """``FollowPath.Result.code`` values (agv_interfaces/action/FollowPath.action)."""

    REACHED = 0
    CANCELED = 1
    PREEMPTED = 2
    INVALID_PATH = 3
    STOPPED = 4


#: Latched stops that end a goal: the tracker holds until an operator acts (an AGV pushed
#: off its path does not come back by itself). Every other stop re-joins on its own and the
#: goal goes on, its feedback naming the stop.
GOAL_ENDING_FAULTS = frozenset({Fault.OFF_PATH})


@dataclass(frozen=True)
class GoalProgress:
    """``FollowPath.Feedback``: how far, how well, and the tracker's safety state."""

    distance_remaining_m: float  # along the reference to the path's end [m]
    distance_to_goal_m: float  # AGV position to the path's last pose [m] (nan: no pose)
    tracking_error: tuple[float, float, float]  # (e1 [m], e2 [m], e3 [rad]); zeros if none
    state: str  # Status value
    cause: str  # latched fault, "" when none


@dataclass(frozen=True)
class GoalEnd:
    """``FollowPath.Result``: how the goal ended and why."""

    code: GoalCode
    reason: str
    distance_to_goal_m: float  # [m] (nan: no pose)


class PathGoal:
    """One accepted goal: the trajectory it made and the point it is to reach."""

    def __init__(self, trajectory: PathTrajectory) -> None:
        self.trajectory = trajectory
        end = trajectory.sample(trajectory.duration_s)
        self.goal_xy = (end.x, end.y)
        self.canceling = False  # a cancel was accepted: the core brakes, the goal ends at rest

    def distance_to_goal_m(self, pose: npt.ArrayLike | None) -> float:
        """|AGV position − the path's last pose| [m] (nan without a pose)."""
        if pose is None:
            return math.nan
        p = np.asarray(pose, dtype=float)
        return math.hypot(float(p[0]) - self.goal_xy[0], float(p[1]) - self.goal_xy[1])

    def distance_remaining_m(self, trajectory_time_s: float) -> float:
        """Arc length of the reference from ``trajectory_time_s`` to its end [m]."""
        s = self.trajectory.profile.evaluate(np.array([trajectory_time_s]))[0]
        return max(0.0, self.trajectory.length_m - float(s[0]))

    def preempted(self, reason: str, pose: npt.ArrayLike | None) -> GoalEnd:
        """The end of a goal replaced by a newer one (``reason`` says by what)."""
        return GoalEnd(GoalCode.PREEMPTED, reason, self.distance_to_goal_m(pose))

    def progress(self, out: TrackerOutput, pose: npt.ArrayLike | None) -> GoalProgress:
        e = (0.0, 0.0, 0.0) if out.error is None else tuple(float(v) for v in out.error[:3])
        return GoalProgress(self.distance_remaining_m(out.trajectory_time_s),
                            self.distance_to_goal_m(pose), e,  # type: ignore[arg-type]
                            out.status.value, out.cause or "")

    def outcome(self, out: TrackerOutput, pose: npt.ArrayLike | None) -> GoalEnd | None:
        """The goal's end after this tick, or None while it goes on.

        REACHED: the reference is at the path's end and the command is zero (the stop at the
        end's rest is done). CANCELED: after a cancel, once the brake has brought the command
        to zero. STOPPED: a latched stop of :data:`GOAL_ENDING_FAULTS`.
        """
        at_rest = out.v == 0.0 and out.w == 0.0
        dist = self.distance_to_goal_m(pose)
        if self.canceling:
            if out.status is Status.CANCELED and at_rest:
                return GoalEnd(GoalCode.CANCELED, "the AGV braked to rest", dist)
            return None
        if out.status is Status.FINISHED and at_rest:
            return GoalEnd(GoalCode.REACHED, f"{dist:.3f} m from the path's end", dist)
        if out.status is Status.FAULT and out.cause in GOAL_ENDING_FAULTS:
            return GoalEnd(GoalCode.STOPPED, f"{out.cause}: {out.detail}", dist)
        return None
