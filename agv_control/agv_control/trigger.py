"""When ``backstepping_tracker`` computes a command: pure Python, no rclpy.

Two policies (parameter ``control_trigger``), a trade-off between a regular command
period and latency:

* ``timer`` — a fixed-rate timer at ``rate_hz`` computes every command. The period is
  exactly regular (what a textbook discrete-time controller assumes), but a fresh pose
  waits for the next tick: on average half a period (10 ms at 50 Hz), up to a full one.
* ``pose`` (default) — every new pose computes a command at once in the pose callback
  (pose → /cmd_vel in about a millisecond). A watchdog at ``rate_hz`` computes one
  whenever no command went out for one period, so /cmd_vel is never slower than
  ``rate_hz`` and a stale pose still brakes within ``pose_timeout_s`` + one period. The
  interval between commands is then irregular: the core integrates and limits with the
  actual interval (see :mod:`agv_control.tracker_core`). A token bucket caps the
  pose-triggered commands at ``max_rate_hz`` sustained (bursts of :data:`BURST`, e.g. an
  odometry pose and the scan-corrected pose of the same instant), so a flood of poses
  cannot flood /cmd_vel; a pose over the cap is served by a one-shot timer one cap period
  later (or by the watchdog, whichever comes first).

Times are node-clock seconds (wall or sim time).
"""

from __future__ import annotations

from enum import StrEnum

from agv_control.errors import AgvControlError


class ControlTrigger(StrEnum):
    POSE = "pose"
    TIMER = "timer"


#: Values of the ``control_trigger`` parameter.
TRIGGERS: tuple[str, ...] = tuple(t.value for t in ControlTrigger)

#: Pose-triggered commands allowed back to back before the ``max_rate_hz`` cap bites.
BURST = 3

#: Slack on "one period has passed" for a timer that fires a little early [s].
_EPS_S = 1e-6


class TriggerError(AgvControlError, ValueError):
    """A rate cap or trigger that cannot work (non-positive rate, empty bucket)."""


class RateCap:
    """Token bucket: ``rate_hz`` tokens per second of node clock, at most ``burst`` stored."""

    def __init__(self, rate_hz: float, burst: int = BURST) -> None:
        if not rate_hz > 0.0 or burst < 1:
            raise TriggerError(f"rate cap needs rate_hz > 0 and burst >= 1, got {rate_hz}, {burst}")
        self.rate_hz = rate_hz
        self.burst = burst
        self._tokens = float(burst)
        self._at_s: float | None = None

    def _refill(self, now_s: float) -> None:
        if self._at_s is not None and now_s > self._at_s:
            self._tokens = min(float(self.burst),
                               self._tokens + (now_s - self._at_s) * self.rate_hz)
        if self._at_s is None or now_s > self._at_s:
            self._at_s = now_s  # a clock that went back neither adds nor removes tokens

    def available(self, now_s: float) -> bool:
        """A token is there at ``now_s``."""
        self._refill(now_s)
        return self._tokens >= 1.0 - 1e-9

    def take(self, now_s: float) -> None:
        """Spend one token (callers check :meth:`available` first)."""
        self._refill(now_s)
        self._tokens = max(0.0, self._tokens - 1.0)


class CommandScheduler:
    """Decides which callback computes the next command (see module docstring)."""

    def __init__(self, trigger: str, rate_hz: float, max_rate_hz: float,
                 burst: int = BURST) -> None:
        self.trigger = ControlTrigger(trigger)
        self.period_s = 1.0 / rate_hz
        self.cap = RateCap(max_rate_hz, burst)
        self._last_cmd_s: float | None = None
        self._pending = False

    @property
    def pending(self) -> bool:
        """A pose arrived over the rate cap and has no command yet."""
        return self._pending

    @property
    def cap_period_s(self) -> float:
        """After this long [s] the cap has a token again (the one-shot timer's period)."""
        return 1.0 / self.cap.rate_hz

    def on_pose(self, now_s: float) -> bool:
        """A new pose arrived: compute a command now?"""
        if self.trigger is ControlTrigger.TIMER:
            return False
        if self.cap.available(now_s):
            return True
        self._pending = True
        return False

    def on_timer(self, now_s: float) -> bool:
        """The ``rate_hz`` timer fired: compute a command now?

        Timer trigger: always. Pose trigger (watchdog): when no command went out for one
        period (or none yet).
        """
        if self.trigger is ControlTrigger.TIMER or self._last_cmd_s is None:
            return True
        return now_s - self._last_cmd_s >= self.period_s - _EPS_S or now_s < self._last_cmd_s

    def on_cap_timer(self, now_s: float) -> bool:
        """The one-shot cap timer fired: serve the pending pose now?"""
        return self._pending and self.cap.available(now_s)

    def commanded(self, now_s: float, *, pose_triggered: bool) -> None:
        """A command was published at ``now_s`` (pose-triggered ones spend a cap token)."""
        if pose_triggered:
            self.cap.take(now_s)
        self._last_cmd_s = now_s
        self._pending = False

    def reset(self) -> None:
        """Forget the command history (the clock jumped back)."""
        self._last_cmd_s = None
        self._pending = False
        self.cap = RateCap(self.cap.rate_hz, self.cap.burst)
