"""Pure core of the ``play`` node: configuration and the playback schedule (no rclpy).

A bag message recorded at log time ``t`` is published at wall time
``wall_start + (t - bag_start) / rate``; ``/clock`` (when published) ticks every
``1 / clock_rate_hz`` wall seconds with the bag time reached at that instant, and a
last tick carries the last message's log time, so a ``use_sim_time`` node sees the
bag's own time line (as ``ros2 bag play --clock`` does).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Generic, TypeVar

from agv_msgs_py.config import ConfigError, param, validate_fields

T = TypeVar("T")


@dataclass(frozen=True)
class PlayConfig:
    """Parameters of the ``play`` node."""

    input: str = param("", "MCAP file to play (required)", read_only=True)
    rate: float = param(1.0, "Playback speed factor (2.0 = twice as fast) [-]",
                        min=0.01, max=1000.0, read_only=True)
    loop: bool = param(False, "Start again from the beginning when the bag ends", read_only=True)
    topics: tuple[str, ...] = param((), "Topics to play (empty = every topic in the bag)",
                                    read_only=True)
    publish_clock: bool = param(True, "Publish /clock from the bag's log times (the bag's /clock "
                                "topic, if any, is then not replayed)", read_only=True)
    clock_rate_hz: float = param(100.0, "Rate of /clock messages (wall clock) [Hz]",
                                 min=1.0, max=1000.0, read_only=True)
    start_delay_s: float = param(1.0, "Wall time between creating the publishers and the first "
                                 "message, for discovery [s]", min=0.0, max=60.0, read_only=True)
    playback_duration_s: float = param(0.0, "Bag time to play from the bag's first message, "
                                       "0 = all of it (ros2 bag play --playback-duration) [s]",
                                       min=0.0, max=1e9, read_only=True)
    wait_for_subscribers: bool = param(False, "Before starting, wait until every played topic "
                                       "has at least one subscriber", read_only=True)

    def __post_init__(self) -> None:
        validate_fields(self)
        if not self.input:
            raise ConfigError("input", "no bag given: set -p input:=<file.mcap>")


@dataclass(frozen=True)
class PlaybackEvent(Generic[T]):
    """Something to do at ``wall_offset_ns`` after the start of a playback pass.

    ``item`` is the message to publish, or None for a /clock tick carrying ``bag_time_ns``.
    """

    wall_offset_ns: int
    bag_time_ns: int
    item: T | None


def wall_offset_ns(log_time_ns: int, bag_start_ns: int, rate: float) -> int:
    """Wall time after the pass start at which a message of ``log_time_ns`` is due [ns]."""
    return round((log_time_ns - bag_start_ns) / rate)


def bag_time_ns(wall_offset: int, bag_start_ns: int, rate: float) -> int:
    """Bag time reached ``wall_offset`` ns after the pass start (inverse of wall_offset_ns)."""
    return bag_start_ns + round(wall_offset * rate)


def playback_events(items: Iterable[tuple[int, T]], *, rate: float,
                    clock_rate_hz: float | None, duration_ns: int | None = None
                    ) -> Iterator[PlaybackEvent[T]]:
    """Merge messages (``(log_time_ns, item)`` in log-time order) with /clock ticks.

    Events come in wall-time order; at equal times a clock tick precedes the message.
    ``clock_rate_hz=None`` gives messages only. The first tick is at the first message's
    log time, the last one carries the last message's log time. Log times that go
    backwards (not in order) are published at once, never scheduled in the past.
    """
    if not (rate > 0 and math.isfinite(rate)):
        raise ValueError(f"rate must be positive and finite, got {rate}")
    period_ns = None
    if clock_rate_hz is not None:
        if not (clock_rate_hz > 0 and math.isfinite(clock_rate_hz)):
            raise ValueError(f"clock_rate_hz must be positive, got {clock_rate_hz}")
        period_ns = max(1, round(1e9 / clock_rate_hz))
    bag_start: int | None = None
    next_tick = 0
    last_offset = 0
    last_clock = -1
    max_log = -1
    for log_time, item in items:
        if bag_start is None:
            bag_start = log_time
        if duration_ns is not None and log_time - bag_start > duration_ns:
            break
        max_log = max(max_log, log_time)
        offset = max(wall_offset_ns(log_time, bag_start, rate), last_offset)
        if period_ns is not None:
            while next_tick <= offset:
                t = bag_time_ns(next_tick, bag_start, rate)
                if t > last_clock:
                    yield PlaybackEvent(next_tick, t, None)
                    last_clock = t
                next_tick += period_ns
        last_offset = offset
        yield PlaybackEvent(offset, log_time, item)
    if period_ns is not None and max_log > last_clock:
        yield PlaybackEvent(last_offset, max_log, None)
