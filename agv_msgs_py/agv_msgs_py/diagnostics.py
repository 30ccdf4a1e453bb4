"""Node health for ``/diagnostics``: input rates, latency, staleness; pure, no rclpy.

Each node keeps one :class:`InputMonitor` per input topic and reports
:class:`TaskStatus` entries named as diagnostic_updater names them (``"<node>: <task>"``).
Arrival times are on the steady (wall) clock, so a dead input is seen even when the
node's sim-time clock stopped with it; latency is receive time minus header stamp on the
node's ROS clock. Design notes: ``docs/operations.md``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field

from agv_msgs_py.config import ConfigError, param, validate_fields
from agv_msgs_py.conventions import DiagnosticLevel

#: A latency beyond this, of either sign, is no delay but two time bases [s]: header stamps
#: on the wall clock read on sim time, or the reverse (they differ by the epoch, ~1.8e9 s;
#: a node started by hand without ``use_sim_time`` beside a simulator does it). Any real
#: input's latency is below the stale timeout (600 s at most), far under this.
CLOCK_MISMATCH_S = 3600.0

#: Field name of the diagnostics sub-configuration in a node's config (``diagnostics.*``).
DIAGNOSTICS_FIELD = "diagnostics"


@dataclass(frozen=True)
class DiagnosticsConfig:
    """How a node reports on ``/diagnostics``."""

    period_s: float = param(1.0, "Period of the /diagnostics heartbeat [s, wall]; a level "
                                 "change is published at once", min=0.05, max=60.0,
                        read_only=True)
    stale_timeout_s: float = param(1.0, "An input with no message for this long [s, wall] is "
                                        "reported ERROR (WARN for optional inputs)",
                                   min=0.05, max=600.0, read_only=True)
    window_s: float = param(5.0, "Window of the rate and latency figures [s, wall]",
                            min=0.5, max=600.0, read_only=True)
    hardware_id: str = param("", "hardware_id of the statuses ('' = the node's namespace "
                                 "without '/', 'agv' in the root namespace)", read_only=True)

    def __post_init__(self) -> None:
        validate_fields(self)
        if self.stale_timeout_s > self.window_s:
            raise ConfigError("stale_timeout_s", "must not exceed window_s")

    @property
    def check_period_s(self) -> float:
        """How often staleness is checked [s]: a level change is published within this."""
        return min(0.25, self.period_s, self.stale_timeout_s / 4.0)


def status_name(node: str, task: str) -> str:
    """A status name as diagnostic_updater builds it: ``"<node name>: <task>"``."""
    return f"{node}: {task}"


def hardware_id_for(namespace: str, configured: str = "") -> str:
    """``configured`` or the namespace without slashes (``/agv1`` → ``agv1``; root → ``agv``)."""
    if configured:
        return configured
    ns = namespace.strip("/").replace("/", "_")
    return ns or "agv"


@dataclass
class TaskStatus:
    """One diagnostic status: level, one-line message, key/value figures (as text)."""

    name: str
    level: DiagnosticLevel
    message: str
    values: dict[str, str] = field(default_factory=dict)


def _fmt(value: float, digits: int = 3) -> str:
    return "nan" if not math.isfinite(value) else f"{value:.{digits}f}"


class InputMonitor:
    """Arrivals of one input topic: rate and latency over a window, staleness, counters.

    ``required`` inputs go ERROR when stale, optional ones WARN. ``created_s`` starts the
    staleness clock: an input that never arrives is stale ``stale_timeout_s`` after it.
    """

    def __init__(self, topic: str, config: DiagnosticsConfig, created_s: float, *,
                 required: bool = True, expected_rate_hz: float | None = None) -> None:
        self.topic = topic
        self.config = config
        self.required = required
        self.expected_rate_hz = expected_rate_hz
        self._created_s = created_s
        self._arrivals: deque[tuple[float, float]] = deque()  # (wall s, latency s)
        self.count = 0
        self.dropped = 0
        self.late = 0
        self.last_wall_s: float | None = None

    def on_message(self, wall_s: float, latency_s: float = math.nan) -> None:
        """One message arrived at ``wall_s`` (steady clock) with ``latency_s`` (ROS clock)."""
        self.count += 1
        self.last_wall_s = wall_s
        self._arrivals.append((wall_s, latency_s))
        self._trim(wall_s)

    def _trim(self, now_s: float) -> None:
        horizon = now_s - self.config.window_s
        while self._arrivals and self._arrivals[0][0] < horizon:
            self._arrivals.popleft()

    def age_s(self, now_s: float) -> float:
        """Time since the last message (since creation when none came) [s]."""
        return now_s - (self.last_wall_s if self.last_wall_s is not None else self._created_s)

    def stale(self, now_s: float) -> bool:
        return self.age_s(now_s) > self.config.stale_timeout_s

    def clock_mismatch(self, now_s: float) -> bool:
        """True when a latency in the window is beyond :data:`CLOCK_MISMATCH_S`."""
        self._trim(now_s)
        return any(abs(lt) > CLOCK_MISMATCH_S for _, lt in self._arrivals if math.isfinite(lt))

    def level(self, now_s: float) -> DiagnosticLevel:
        """ERROR on a clock mismatch; ERROR (WARN if optional) when stale; WARN below half
        the expected rate; else OK."""
        if self.clock_mismatch(now_s):
            return DiagnosticLevel.ERROR
        if self.stale(now_s):
            return DiagnosticLevel.ERROR if self.required else DiagnosticLevel.WARN
        if (self.expected_rate_hz is not None and self._window_full(now_s)
                and self.rate_hz(now_s) < 0.5 * self.expected_rate_hz):
            return DiagnosticLevel.WARN
        return DiagnosticLevel.OK

    def _window_full(self, now_s: float) -> bool:
        return now_s - self._created_s >= self.config.window_s

    def rate_hz(self, now_s: float) -> float:
        """Messages per second over the window (the time since creation while shorter),
        as diagnostic_updater's FrequencyStatus counts: it falls when the input stops."""
        self._trim(now_s)
        span = min(self.config.window_s, now_s - self._created_s)
        return len(self._arrivals) / span if span > 0 else 0.0

    def latency_s(self, now_s: float) -> tuple[float, float]:
        """(mean, max) latency over the window [s]; nan when none is known."""
        self._trim(now_s)
        lat = [lt for _, lt in self._arrivals if math.isfinite(lt)]
        if not lat:
            return math.nan, math.nan
        return sum(lat) / len(lat), max(lat)

    def status(self, node: str, now_s: float) -> TaskStatus:
        """The ``"<node>: <topic> input"`` status."""
        level = self.level(now_s)
        rate = self.rate_hz(now_s)
        mean_lat, max_lat = self.latency_s(now_s)
        age = self.age_s(now_s)
        if self.clock_mismatch(now_s):
            msg = (f"clock mismatch: latency {mean_lat:.3g} s, the stamps and this node's clock "
                   "are on different time bases (use_sim_time?)")
        elif self.stale(now_s):
            msg = (f"no message for {age:.1f} s" if self.last_wall_s is not None
                   else f"no message received in {age:.1f} s")
        elif level is DiagnosticLevel.WARN:
            msg = f"rate {rate:.1f} Hz below half the expected {self.expected_rate_hz:g} Hz"
        else:
            msg = f"{rate:.1f} Hz"
        values = {"topic": self.topic, "rate_hz": _fmt(rate, 2),
                  "latency_mean_s": _fmt(mean_lat, 4), "latency_max_s": _fmt(max_lat, 4),
                  "age_s": _fmt(age, 2), "received": str(self.count),
                  "dropped": str(self.dropped), "late": str(self.late)}
        if self.expected_rate_hz is not None:
            values["expected_rate_hz"] = _fmt(self.expected_rate_hz, 2)
        return TaskStatus(status_name(node, f"{self.topic.lstrip('/')} input"), level, msg,
                          values)


class DiagnosticsReporter:
    """When to publish: every ``period_s`` and at once when any level changed."""

    def __init__(self, config: DiagnosticsConfig) -> None:
        self.config = config
        self._last_publish_s: float | None = None
        self._last_levels: tuple[tuple[str, int], ...] | None = None

    def due(self, now_s: float, statuses: list[TaskStatus]) -> bool:
        """True when ``statuses`` are to be published now (and remembers them as published)."""
        levels = tuple((s.name, int(s.level)) for s in statuses)
        periodic = (self._last_publish_s is None
                    or now_s - self._last_publish_s >= self.config.period_s - 1e-6)
        if not periodic and levels == self._last_levels:
            return False
        self._last_publish_s, self._last_levels = now_s, levels
        return True


def summary_status(name: str, level: DiagnosticLevel, message: str,
                   values: Mapping[str, object]) -> TaskStatus:
    """A status with its figures converted to text (floats with 3 decimals)."""
    text = {k: (_fmt(v) if isinstance(v, float) else str(v)) for k, v in values.items()}
    return TaskStatus(name, level, message, text)
