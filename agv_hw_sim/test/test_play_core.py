"""Playback schedule and record/play configuration (pure cores, no DDS)."""

from __future__ import annotations

import datetime as dt
import os
from pathlib import Path

import pytest

from agv_hw_sim.play_core import PlayConfig, bag_time_ns, playback_events, wall_offset_ns
from agv_hw_sim.record_core import (
    RecordConfig,
    default_file_name,
    output_path,
    topics_to_record,
)
from agv_msgs_py.config import ConfigError, config_from_mapping

MS = 1_000_000


def test_wall_offsets_scale_with_rate_and_invert() -> None:
    # 2.0 s of bag time at rate 4 takes 0.5 s of wall time, and back.
    assert wall_offset_ns(12_000 * MS, 10_000 * MS, 4.0) == 500 * MS
    assert bag_time_ns(500 * MS, 10_000 * MS, 4.0) == 12_000 * MS
    assert wall_offset_ns(10_250 * MS, 10_000 * MS, 0.5) == 500 * MS


def test_messages_only_keep_bag_spacing_divided_by_rate() -> None:
    items = [(1_000 * MS, "a"), (1_040 * MS, "b"), (1_100 * MS, "c")]
    ev = list(playback_events(items, rate=2.0, clock_rate_hz=None))
    assert [(e.wall_offset_ns, e.item) for e in ev] == [(0, "a"), (20 * MS, "b"), (50 * MS, "c")]
    assert [e.bag_time_ns for e in ev] == [1_000 * MS, 1_040 * MS, 1_100 * MS]


def test_clock_ticks_interleave_and_end_on_last_message_time() -> None:
    items = [(5_000 * MS, "a"), (5_035 * MS, "b")]
    ev = list(playback_events(items, rate=1.0, clock_rate_hz=100.0))
    # ticks at 0, 10, 20, 30 ms (bag 5.000 .. 5.030 s), then the final tick at 5.035 s
    ticks = [e for e in ev if e.item is None]
    assert [e.bag_time_ns for e in ticks] == [5_000 * MS, 5_010 * MS, 5_020 * MS, 5_030 * MS,
                                              5_035 * MS]
    # a tick due at the same instant as a message comes first; order is wall-time order
    assert ev[0].item is None and ev[1].item == "a"
    offsets = [e.wall_offset_ns for e in ev]
    assert offsets == sorted(offsets)
    # the clock never goes backwards and never passes a message not yet published
    published_up_to = -1
    last_clock = -1
    for e in ev:
        if e.item is None:
            assert e.bag_time_ns > last_clock
            last_clock = e.bag_time_ns
        else:
            published_up_to = e.bag_time_ns
            assert last_clock <= published_up_to


def test_clock_rate_is_in_wall_time_at_any_playback_rate() -> None:
    items = [(0, "a"), (1_000 * MS, "b")]  # one second of bag
    ev = list(playback_events(items, rate=4.0, clock_rate_hz=20.0))
    ticks = [e for e in ev if e.item is None]
    # 0.25 s of wall time at 20 Hz -> ticks at 0, 50, ..., 250 ms wall = 0, 0.2, ... 1.0 s bag
    assert [e.wall_offset_ns for e in ticks] == [k * 50 * MS for k in range(6)]
    assert [e.bag_time_ns for e in ticks] == [k * 200 * MS for k in range(6)]


def test_out_of_order_log_times_are_published_at_once() -> None:
    items = [(100 * MS, "a"), (300 * MS, "b"), (200 * MS, "late")]
    ev = list(playback_events(items, rate=1.0, clock_rate_hz=None))
    assert [(e.item, e.wall_offset_ns) for e in ev] == [("a", 0), ("b", 200 * MS),
                                                       ("late", 200 * MS)]


def test_a_playback_duration_ends_the_pass_and_the_clock_at_the_last_message_in_it() -> None:
    items = [(1_000 * MS, "a"), (1_500 * MS, "b"), (2_000 * MS, "c"), (2_001 * MS, "d")]
    ev = list(playback_events(items, rate=1.0, clock_rate_hz=2.0, duration_ns=1_000 * MS))
    assert [e.item for e in ev if e.item is not None] == ["a", "b", "c"]  # 2.001 s is past it
    assert max(e.bag_time_ns for e in ev if e.item is None) == 2_000 * MS


def test_empty_input_and_bad_rates() -> None:
    assert list(playback_events([], rate=1.0, clock_rate_hz=50.0)) == []
    with pytest.raises(ValueError, match="rate must be positive"):
        list(playback_events([(0, "a")], rate=0.0, clock_rate_hz=None))
    with pytest.raises(ValueError, match="clock_rate_hz must be positive"):
        list(playback_events([(0, "a")], rate=1.0, clock_rate_hz=float("nan")))


def test_play_config_requires_input_and_checks_ranges() -> None:
    with pytest.raises(ConfigError, match="parameter 'input': no bag given"):
        PlayConfig()
    with pytest.raises(ConfigError, match="parameter 'rate'"):
        PlayConfig(input="x.mcap", rate=0.0)
    cfg = config_from_mapping(PlayConfig, {"input": "b.mcap", "rate": 2, "topics": ["/scan"]})
    assert cfg.rate == 2.0 and cfg.topics == ("/scan",) and cfg.publish_clock


def test_record_config_and_output_path(tmp_path: Path) -> None:
    now = dt.datetime(2026, 3, 4, 5, 6, 7)
    assert default_file_name(now) == "recording_20260304_050607.mcap"
    assert output_path(str(tmp_path), now) == str(tmp_path / "recording_20260304_050607.mcap")
    assert output_path("out/run.mcap", now) == os.path.abspath("out/run.mcap")
    assert output_path("", now) == os.path.abspath("recording_20260304_050607.mcap")
    with pytest.raises(ConfigError, match="parameter 'compression'"):
        RecordConfig(compression="brotli")
    with pytest.raises(ConfigError, match="parameter 'chunk_size_bytes'"):
        RecordConfig(chunk_size_bytes=10)
    with pytest.raises(ConfigError, match="parameter 'topics': contains an empty"):
        RecordConfig(topics=("/scan", ""))


def test_topics_to_record_selects_new_unambiguous_topics() -> None:
    graph = [("/scan", ["sensor_msgs/msg/LaserScan"]), ("/rosout", ["rcl_interfaces/msg/Log"]),
             ("/odd", ["std_msgs/msg/String", "std_msgs/msg/Int32"]),
             ("/joint_states", ["sensor_msgs/msg/JointState"])]
    excl = ("/rosout",)
    assert topics_to_record(graph, (), excl, ()) == [
        ("/joint_states", "sensor_msgs/msg/JointState"), ("/scan", "sensor_msgs/msg/LaserScan")]
    assert topics_to_record(graph, ("/scan", "/absent"), excl, ()) == [
        ("/scan", "sensor_msgs/msg/LaserScan")]
    assert topics_to_record(graph, (), excl, ("/scan",)) == [
        ("/joint_states", "sensor_msgs/msg/JointState")]


def test_hidden_topics_are_recorded_only_when_named() -> None:
    """An action's topics are hidden (rcl: a token starting with '_'): left out of 'every
    topic', as ros2 bag record does, and recorded when asked for by name."""
    feedback = "/follow_path/_action/feedback"
    graph = [("/scan", ["sensor_msgs/msg/LaserScan"]),
             (feedback, ["agv_interfaces/action/FollowPath_FeedbackMessage"]),
             ("/follow_path/_action/status", ["action_msgs/msg/GoalStatusArray"]),
             ("/_private", ["std_msgs/msg/String"])]
    assert topics_to_record(graph, (), (), ()) == [("/scan", "sensor_msgs/msg/LaserScan")]
    assert topics_to_record(graph, (feedback,), (), ()) == [
        (feedback, "agv_interfaces/action/FollowPath_FeedbackMessage")]


CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"


def test_shipped_record_yaml_is_the_dataclass_defaults() -> None:
    from agv_msgs_py.config import load_ros_parameters

    values = load_ros_parameters(str(CONFIG_DIR / "record.yaml"), "record")
    assert config_from_mapping(RecordConfig, values) == RecordConfig()
    assert set(values) == {f for f in RecordConfig.__dataclass_fields__}


def test_shipped_play_yaml_is_the_dataclass_defaults_but_needs_input() -> None:
    from agv_msgs_py.config import load_ros_parameters

    values = load_ros_parameters(str(CONFIG_DIR / "play.yaml"), "play")
    assert set(values) == {f for f in PlayConfig.__dataclass_fields__}
    with pytest.raises(ConfigError, match="parameter 'input'"):
        config_from_mapping(PlayConfig, values)
    values["input"] = "bag.mcap"
    assert config_from_mapping(PlayConfig, values) == PlayConfig(input="bag.mcap")
