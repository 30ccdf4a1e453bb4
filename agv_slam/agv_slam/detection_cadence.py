"""When the next detection is expected: the cadence the pipeline learns from the detections'
stamps, so that a wheel state's estimate can wait for the detection at or before it (no rclpy).

Design notes: ``docs/design.md`` (agv_slam/agv_slam/slam_pipeline.py, "held estimates").
"""

from __future__ import annotations


class DetectionCadence:
    """The detection interval and the stamp the next detection is expected at [ns]."""

    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        """Forget the cadence (a reset): nothing is expected until two detections came."""
        self.seen_ns: int | None = None  # newest detection stamp received
        self.dt_ns: int | None = None  # the shorter of the last two detection intervals
        self.last_dt_ns: int | None = None  # the last detection interval
        self.expect_ns: int | None = None  # next detection expected here (None: none)
        self.in_time = True  # the newest detection came before the wheel state after it

    def note(self, stamp_ns: int, newest_wheel_ns: int | None, wheel_dt_ns: int | None) -> None:
        """Learn from any detection newer than the newest seen: the next is expected one
        interval on, the shorter of the last two (a lost scan doubles one interval)."""
        if self.seen_ns is not None:
            if stamp_ns <= self.seen_ns:
                return
            self.in_time = (newest_wheel_ns is None or wheel_dt_ns is None
                            or newest_wheel_ns - stamp_ns < wheel_dt_ns)
            dt = stamp_ns - self.seen_ns
            self.dt_ns = dt if self.last_dt_ns is None else min(dt, self.last_dt_ns)
            self.last_dt_ns = dt
            self.expect_ns = stamp_ns + self.dt_ns
        self.seen_ns = stamp_ns

    def awaits(self, newest_wheel_ns: int | None, wheel_dt_ns: int | None) -> bool:
        """A detection is expected at or before the newest wheel state (and not yet in).

        Expected one detection interval after the newest detection, less a quarter of the
        smaller of that interval and the wheel-state interval (stamp jitter) — while the
        detections come in time (a late one arrives after the wheel state that would wait).
        """
        if (self.expect_ns is None or newest_wheel_ns is None or wheel_dt_ns is None
                or not self.in_time):
            return False
        assert self.dt_ns is not None
        slack = min(self.dt_ns, wheel_dt_ns) // 4
        return self.expect_ns - slack <= newest_wheel_ns
