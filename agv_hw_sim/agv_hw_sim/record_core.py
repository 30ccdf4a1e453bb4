"""Pure core of the ``record`` node: configuration, output path, topic selection (no rclpy).

Time stamps: ``log_time`` is the receive time on the recorder's ROS clock, so a recorder
started with ``use_sim_time:=true`` stamps in sim time (then matching the messages'
header stamps = ``publish_time``); before the first /clock message that clock reads 0.
"""

from __future__ import annotations

import datetime as _dt
import os
from collections.abc import Iterable
from dataclasses import dataclass

from agv_msgs_py.bag_metadata import (
    CLOCK_KEY,
    CLOCK_SIM,
    CLOCK_SYSTEM,
    LOG_TIME_KEY,
    LOG_TIME_RECEIPT,
)
from agv_msgs_py.config import ConfigError, param, validate_fields

#: Queue depth of the recorder's subscriptions (a recorder must not drop under bursts).
RECORD_QUEUE_DEPTH = 100


@dataclass(frozen=True)
class RecordConfig:
    """Parameters of the ``record`` node."""

    output: str = param("", "Output MCAP file; a directory (or '' = the working directory) "
                        "gets recording_<date>_<time>.mcap", read_only=True)
    topics: tuple[str, ...] = param((), "Topics to record (empty = every topic discovered, "
                                    "polled every discovery_period_s)", read_only=True)
    exclude_topics: tuple[str, ...] = param(("/rosout", "/parameter_events"),
                                            "Topics never recorded", read_only=True)
    chunk_size_bytes: int = param(1 << 20, "MCAP chunk size (uncompressed) [bytes]; a SIGKILL "
                                  "loses at most the chunk being built", min=4096,
                                  max=1 << 30, read_only=True)
    compression: str = param("zstd", "Chunk compression", choices=("zstd", "lz4", "none"),
                             read_only=True)
    flush_period_s: float = param(5.0, "Finish the chunk being built at least this often "
                                  "(wall clock), bounding what a SIGKILL can lose; 0 = only "
                                  "when chunk_size_bytes is reached [s]", min=0.0, max=3600.0,
                                  read_only=True)
    discovery_period_s: float = param(0.5, "Period of the topic-graph poll for new topics "
                                      "(wall clock) [s]",
                                      min=0.05, max=60.0, read_only=True)

    def __post_init__(self) -> None:
        validate_fields(self)
        for t in self.topics:
            if not t:
                raise ConfigError("topics", "contains an empty topic name")


def default_file_name(now: _dt.datetime) -> str:
    """``recording_YYYYmmdd_HHMMSS.mcap`` (rosbag2 names its bags ``rosbag2_<date>``)."""
    return now.strftime("recording_%Y%m%d_%H%M%S.mcap")


def output_path(output: str, now: _dt.datetime) -> str:
    """The file to write for the ``output`` parameter (a directory gets a dated name)."""
    if not output:
        return os.path.abspath(default_file_name(now))
    if output.endswith(os.sep) or os.path.isdir(output):
        return os.path.abspath(os.path.join(output, default_file_name(now)))
    return os.path.abspath(output)


def log_time_custom_data(use_sim_time: bool) -> dict[str, str]:
    """``custom_data`` of the recorder's bags: log time = receipt on its ROS clock, which is
    sim time (``/clock``) with ``use_sim_time`` and the system clock otherwise."""
    return {LOG_TIME_KEY: LOG_TIME_RECEIPT, CLOCK_KEY: CLOCK_SIM if use_sim_time else CLOCK_SYSTEM}


def is_hidden_name(name: str) -> bool:
    """rcl's hidden-name rule: a token of the name starts with ``_``."""
    return any(token.startswith("_") for token in name.split("/"))


def topics_to_record(discovered: Iterable[tuple[str, list[str]]], wanted: Iterable[str],
                     excluded: Iterable[str], already: Iterable[str]) -> list[tuple[str, str]]:
    """New ``(topic, type)`` pairs to subscribe to from a graph snapshot.

    ``wanted`` empty means every topic but the hidden ones (a name token starting with
    ``_``: an action's ``_action/feedback`` and ``_action/status``, as ``ros2 bag record``
    leaves them out without ``--include-hidden-topics``); a hidden topic is recorded when
    named in ``wanted``. Topics with several types on the graph are skipped (ambiguous), as
    are excluded and already-recorded ones.
    """
    wanted_set, excluded_set, done = set(wanted), set(excluded), set(already)
    out = []
    for name, types in discovered:
        if name in done or name in excluded_set or (wanted_set and name not in wanted_set):
            continue
        if not wanted_set and is_hidden_name(name):
            continue
        if len(types) != 1:
            continue
        out.append((name, types[0]))
    return sorted(out)
