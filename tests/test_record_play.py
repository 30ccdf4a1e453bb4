"""record / play as real processes over DDS: contents, byte-identical replay, /clock, faults.

Every wait is on data (graph state, bag contents, process exit) with a deadline.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import time
import warnings
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, LaserScan

from agv_msgs_py import conventions as cv
from agv_msgs_py import conversions as conv
from agv_msgs_py import qos
from agv_msgs_py.mcap_io import (
    BagMessage,
    McapTruncatedWarning,
    McapWriter,
    bag_summary,
    deserialize,
    message_class,
    read_bag_metadata,
    read_messages,
)
from agv_msgs_py.type_hash import installed_type_hash

pytestmark = pytest.mark.integration

START_TIMEOUT_S = 30.0  # wall: process start + discovery on a loaded 2-core machine


# --- helpers -------------------------------------------------------------------------
def quiet_read(path: Path, topics: list[str] | None = None) -> list[BagMessage]:
    """Messages of a (possibly unfinished) bag, without the truncation warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", McapTruncatedWarning)
        try:
            return list(read_messages(path, topics))
        except Exception:  # noqa: BLE001 - not created yet / header not written yet
            return []


def wait_bag(path: Path, predicate: Callable[[list[BagMessage]], bool], timeout_s: float,
             what: str) -> list[BagMessage]:
    """Poll a bag being recorded (its flushed chunks) until ``predicate`` holds."""
    deadline = time.monotonic() + timeout_s
    while True:
        msgs = quiet_read(path) if path.exists() else []
        if predicate(msgs):
            return msgs
        if time.monotonic() > deadline:
            counts = defaultdict(int)
            for m in msgs:
                counts[m.topic] += 1
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what} in "
                                 f"{path.name} (have {dict(counts)})")
        time.sleep(0.2)


def by_topic(msgs: list[BagMessage]) -> dict[str, list[BagMessage]]:
    out: dict[str, list[BagMessage]] = defaultdict(list)
    for m in msgs:
        out[m.topic].append(m)
    return out


def wait_subscribed(probe: Any, topics: list[str], timeout_s: float = START_TIMEOUT_S) -> None:
    probe.wait_for(lambda: all(probe.node.count_subscribers(t) >= 1 for t in topics),
                   timeout_s, f"the recorder to subscribe to {topics}")


def wait_exit(proc: Any, timeout_s: float) -> int:
    try:
        return int(proc.proc.wait(timeout=timeout_s))
    except subprocess.TimeoutExpired:
        raise AssertionError(f"{proc.name} did not exit within {timeout_s} s") from None


def start_recorder(launch: Any, out: Path, name: str, **params: Any) -> Any:
    return launch("agv_hw_sim", "record", name=name,
                  params={"output": str(out), "discovery_period_s": 0.2, **params})


def play_and_rerecord(launch: Any, probe: Any, bag: Path, out: Path, rate: float,
                      topics: list[str]) -> tuple[list[BagMessage], float]:
    """Play ``bag`` into a second recorder; returns its messages and play's wall duration."""
    rec = start_recorder(launch, out, "rerecord", topics=[*topics, cv.TOPIC_CLOCK],
                         flush_period_s=0.5)
    t0 = time.monotonic()
    play = launch("agv_hw_sim", "play", params={
        "input": str(bag), "rate": rate, "wait_for_subscribers": True, "start_delay_s": 2.0,
        "topics": list(topics)})  # not /diagnostics etc. that no re-recorder subscribes to
    rc = wait_exit(play, 60.0)
    wall = time.monotonic() - t0
    assert rc == 0, play.log_text()[-2000:]
    assert "done:" in play.log_text()
    want = {t: len(ms) for t, ms in by_topic(quiet_read(bag)).items() if t in topics}
    wait_bag(out, lambda ms: all(len(by_topic(ms)[t]) >= n for t, n in want.items()), 20.0,
             f"the replayed messages {want}")
    rec.proc.send_signal(signal.SIGTERM)  # SIGTERM must finish the file as SIGINT does
    assert wait_exit(rec, 15.0) == 0
    assert "closed" in rec.log_text()
    with warnings.catch_warnings():
        warnings.simplefilter("error", McapTruncatedWarning)  # a finished file
        return list(read_messages(out)), wall


def assert_replayed_byte_identical(original: list[BagMessage], replayed: list[BagMessage],
                                   topics: list[str]) -> None:
    a, b = by_topic(original), by_topic(replayed)
    for t in topics:
        assert [m.data for m in b[t]] == [m.data for m in a[t]], (
            f"{t}: {len(b[t])} replayed vs {len(a[t])} recorded, or bytes differ")
        if "header" in message_class(a[t][0].type_name).get_fields_and_field_types():
            # publish_time = header stamp (headerless types: receive time, which differs)
            assert [m.publish_time_ns for m in b[t]] == [m.publish_time_ns for m in a[t]]


def rosbags_decode_all(path: Path) -> dict[str, list[Any]]:
    """Decode every message with rosbags, from the bag's own schema text only."""
    store = get_typestore(Stores.EMPTY)
    out: dict[str, list[Any]] = defaultdict(list)
    with RosbagsReader(path) as reader:
        for c in reader.connections:
            store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        for conn, _t, raw in reader.messages():
            msgdef = store.get_msgdef(conn.msgtype)
            func = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
            # rclpy's serializer may leave up to 8 padding bytes after the payload, which
            # rosbags' strict size check rejects; decode with its per-type function.
            msg, pos = func(raw[4:], 0, msgdef.cls, store)
            assert len(raw) - 4 - pos < 16
            out[conn.topic].append(msg)
    return out


# --- probe-published stream ------------------------------------------------------------
def test_record_probe_stream_then_play_it_back(launch: Any, probe: Any, tmp_path: Path) -> None:
    bag = tmp_path / "probe.mcap"
    topics = [cv.TOPIC_SCAN, cv.TOPIC_JOINT_STATES, cv.TOPIC_GROUND_TRUTH]
    scan_pub = probe.publisher(cv.TOPIC_SCAN, LaserScan)
    js_pub = probe.publisher(cv.TOPIC_JOINT_STATES, JointState)
    gt_pub = probe.publisher(cv.TOPIC_GROUND_TRUTH, Odometry)
    path_pub = probe.publisher(cv.TOPIC_REFERENCE_PATH, PathMsg)  # latched (transient-local)
    ref_path = conv.make_path(123, cv.FRAME_MAP, np.array([[0.0, -3.0, 0.0], [1.0, -3.0, 0.0]]))
    path_pub.publish(ref_path)  # before the recorder exists: must still be recorded

    rec = start_recorder(launch, bag, "rec_probe", chunk_size_bytes=8192, flush_period_s=0.3,
                         topics=[*topics, cv.TOPIC_REFERENCE_PATH])
    wait_subscribed(probe, [*topics, cv.TOPIC_REFERENCE_PATH])
    n = 40
    sent: dict[str, list[Any]] = defaultdict(list)
    ranges = np.linspace(0.3, 15.0, 361)
    ranges[::9] = math.inf
    for i in range(n):
        stamp = 1_000_000_000 + i * 40_000_000
        scan = conv.make_scan(stamp, cv.FRAME_LASER, ranges + 0.01 * i, -math.pi / 2,
                              math.pi / 360, 0.05, 20.0)
        js = conv.make_joint_state(stamp, [cv.LEFT_WHEEL_JOINT, cv.RIGHT_WHEEL_JOINT],
                                   [0.1 * i, 0.2 * i], [1.0, 2.0])
        gt = conv.make_odometry(stamp, cv.FRAME_MAP, cv.FRAME_BASE_LINK, [0.01 * i, -3.0, 0.0],
                                np.eye(3) * 1e-4)
        for pub, msg, t in ((scan_pub, scan, cv.TOPIC_SCAN), (js_pub, js, cv.TOPIC_JOINT_STATES),
                            (gt_pub, gt, cv.TOPIC_GROUND_TRUTH)):
            pub.publish(msg)
            sent[t].append(msg)
        time.sleep(0.01)  # pacing the publisher (~100 Hz), not waiting for a result

    # Wait on the data itself: the recorder's flushed chunks hold everything reliable.
    wait_bag(bag, lambda ms: all(len(by_topic(ms)[t]) >= n
                                 for t in (cv.TOPIC_JOINT_STATES, cv.TOPIC_GROUND_TRUTH))
             and len(by_topic(ms)[cv.TOPIC_SCAN]) >= n * 0.9, 20.0, f"{n} messages per topic")
    assert rec.stop() == 0
    assert "closed" in rec.log_text()

    recorded = list(read_messages(bag))  # finished file: no warning
    got = by_topic(recorded)
    assert set(got) == {*topics, cv.TOPIC_REFERENCE_PATH}
    assert len(got[cv.TOPIC_REFERENCE_PATH]) == 1
    np.testing.assert_allclose(conv.path_to_array(deserialize(got[cv.TOPIC_REFERENCE_PATH][0])),
                               conv.path_to_array(ref_path))
    for t in (cv.TOPIC_JOINT_STATES, cv.TOPIC_GROUND_TRUTH):
        assert len(got[t]) == n  # reliable: nothing lost
    for t in topics:
        for m in got[t]:
            original = sent[t][(m.publish_time_ns - 1_000_000_000) // 40_000_000]
            assert m.publish_time_ns == conv.stamp_to_ns(original.header.stamp)  # header stamp
            assert m.log_time_ns >= m.publish_time_ns  # received after it was stamped
            back = deserialize(m)
            if t == cv.TOPIC_SCAN:
                np.testing.assert_array_equal(conv.scan_ranges(back), conv.scan_ranges(original))
            elif t == cv.TOPIC_JOINT_STATES:
                assert list(back.position) == list(original.position)
            else:
                assert back.pose.pose.position.x == original.pose.pose.position.x
                assert list(back.pose.covariance) == list(original.pose.covariance)
    summary = bag_summary(bag)
    assert summary["counts"][cv.TOPIC_JOINT_STATES] == n and not summary["truncated"]

    # Play it back at 2x into a second recorder: same bytes, and /clock from the bag.
    probe.node.destroy_publisher(path_pub)  # its latched message would reach recorder 2 too
    replay_topics = [*topics, cv.TOPIC_REFERENCE_PATH]
    replayed, wall_s = play_and_rerecord(launch, probe, bag, tmp_path / "replay.mcap", 2.0,
                                         replay_topics)
    assert_replayed_byte_identical(recorded, replayed, replay_topics)
    clock = [deserialize(m).clock for m in replayed if m.topic == cv.TOPIC_CLOCK]
    clock_ns = [conv.stamp_to_ns(c) for c in clock]
    assert len(clock_ns) > 10 and clock_ns == sorted(clock_ns)
    # ends on the bag's last log time (best effort: allow the last tick or two to be lost)
    assert 0 <= recorded[-1].log_time_ns - clock_ns[-1] <= 50_000_000
    assert clock_ns[0] >= recorded[0].log_time_ns


def test_play_timing_rate_loop_and_topic_selection(launch: Any, probe: Any,
                                                  tmp_path: Path) -> None:
    """A synthetic bag (20 Hz joint states, 10 Hz scans, 2 s) played at 2x, looping."""
    bag = tmp_path / "synthetic.mcap"
    t0 = 50_000_000_000
    with McapWriter(bag) as w:
        for i in range(41):
            t = t0 + i * 50_000_000
            w.write_message(cv.TOPIC_JOINT_STATES, conv.make_joint_state(
                t, [cv.LEFT_WHEEL_JOINT, cv.RIGHT_WHEEL_JOINT], [0.1 * i, 0.0]), t)
            if i % 2 == 0:
                w.write_message(cv.TOPIC_SCAN, conv.make_scan(
                    t, cv.FRAME_LASER, np.ones(361), -math.pi / 2, math.pi / 360, 0.05, 20.0), t)
    probe.watch(cv.TOPIC_JOINT_STATES, JointState)
    probe.watch(cv.TOPIC_SCAN, LaserScan)
    probe.watch(cv.TOPIC_CLOCK, Clock, qos.CLOCK_QOS)
    play = launch("agv_hw_sim", "play", params={
        "input": str(bag), "rate": 2.0, "loop": True, "topics": [cv.TOPIC_JOINT_STATES],
        "wait_for_subscribers": True, "start_delay_s": 1.5})
    probe.wait_for_count(cv.TOPIC_JOINT_STATES, 41 + 10, START_TIMEOUT_S)  # into pass 2
    assert play.stop() == 0  # SIGINT ends a looping play cleanly
    received = probe.received(cv.TOPIC_JOINT_STATES)
    stamps = np.array([conv.stamp_to_ns(r.msg.header.stamp) for r in received]) - t0
    first_pass = received[:41]
    assert stamps[:41].tolist() == [i * 50_000_000 for i in range(41)]  # reliable, in order
    assert stamps[41:51].tolist() == [i * 50_000_000 for i in range(10)]  # looped
    # Wall receive time vs bag time: slope 1 / rate (fit over the first pass, 1 s of wall).
    slope = np.polyfit(stamps[:41] * 1e-9, [r.t_recv for r in first_pass], 1)[0]
    assert slope == pytest.approx(0.5, abs=0.05), slope
    assert probe.messages(cv.TOPIC_SCAN) == []  # not selected
    clock = np.array([conv.stamp_to_ns(c.clock) for c in probe.messages(cv.TOPIC_CLOCK)]) - t0
    assert len(clock) > 20 and clock.min() >= 0 and clock.max() <= 2_000_000_000
    first = clock[: int(np.argmax(np.diff(clock) < 0)) + 1] if (np.diff(clock) < 0).any() \
        else clock
    assert (np.diff(first) > 0).all()  # monotonic within a pass; jumps back on loop


def test_play_refuses_missing_and_corrupt_files(launch: Any, tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"definitely not an MCAP file" * 10)
    for path, why in ((tmp_path / "missing.mcap", "no such file"),
                      (garbage, "not an MCAP file")):
        proc = launch("agv_hw_sim", "play", params={"input": str(path)}, name=f"play_{path.stem}")
        assert wait_exit(proc, START_TIMEOUT_S) == 1
        errors = [ln for ln in proc.log_text().splitlines() if "error" in ln]
        assert len(errors) == 1 and why in errors[0], proc.log_text()
        assert "Traceback" not in proc.log_text()
    bad = launch("agv_hw_sim", "play", params={"input": str(garbage), "rate": -1.0},
                 name="play_bad_rate")
    assert wait_exit(bad, START_TIMEOUT_S) == 2
    assert "parameter 'rate'" in bad.log_text()


# --- the simulator's topics ------------------------------------------------------------------
SIM_TOPICS = [cv.TOPIC_SCAN, cv.TOPIC_JOINT_STATES, cv.TOPIC_GROUND_TRUTH, cv.TOPIC_WORLD_MARKERS]


def test_sim_recording_replays_byte_identical_and_survives_truncation(
        launch: Any, probe: Any, tmp_path: Path) -> None:
    bag = tmp_path / "sim.mcap"
    sim = launch("agv_hw_sim", "agv_sim", params={"real_time_factor": 2.0})
    rec = start_recorder(launch, bag, "rec_sim", chunk_size_bytes=32768, flush_period_s=0.5)
    # 60 scans = 2.4 s of sim time (1.2 s wall at 2x) once everything is discovered.
    wait_bag(bag, lambda ms: len(by_topic(ms)[cv.TOPIC_SCAN]) >= 60, 45.0, "60 scans")
    assert rec.stop() == 0
    sim.stop()  # the live sim must not publish into the replay
    recorded = list(read_messages(bag))
    got = by_topic(recorded)
    assert set(SIM_TOPICS) | {cv.TOPIC_CLOCK} <= set(got), set(got)
    assert len(got[cv.TOPIC_WORLD_MARKERS]) == 1  # latched, published before we subscribed
    assert not {"/rosout", "/parameter_events"} & set(got)  # excluded by default
    # publish_time is the header stamp (sim time); the sim runs at 2x: 25 Hz scans in sim time.
    scan_stamps = np.array([m.publish_time_ns for m in got[cv.TOPIC_SCAN]]) * 1e-9
    assert np.median(np.diff(scan_stamps)) == pytest.approx(0.04, rel=0.05)

    # rosbags (independent implementation) decodes every message to the same values.
    theirs = rosbags_decode_all(bag)
    for t in SIM_TOPICS:
        assert len(theirs[t]) == len(got[t])
    for ours, their in zip(got[cv.TOPIC_SCAN], theirs[cv.TOPIC_SCAN], strict=True):
        np.testing.assert_array_equal(np.asarray(their.ranges),
                                      conv.scan_ranges(deserialize(ours)))
    for ours, their in zip(got[cv.TOPIC_JOINT_STATES], theirs[cv.TOPIC_JOINT_STATES], strict=True):
        mine = deserialize(ours)
        assert list(their.name) == list(mine.name)
        np.testing.assert_array_equal(their.position, np.asarray(mine.position))
    for ours, their in zip(got[cv.TOPIC_GROUND_TRUTH], theirs[cv.TOPIC_GROUND_TRUTH], strict=True):
        mine = deserialize(ours)
        assert their.pose.pose.position.x == mine.pose.pose.position.x
        np.testing.assert_array_equal(their.pose.covariance, np.asarray(mine.pose.covariance))

    # A truncated copy yields exactly the messages of its complete chunks.
    with open(bag, "rb") as fh:
        summary = make_reader(fh).get_summary()
        assert summary is not None and len(summary.chunk_indexes) >= 3
        chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    cut = chunks[len(chunks) // 2].chunk_start_offset + chunks[len(chunks) // 2].chunk_length // 2
    trunc = tmp_path / "sim_cut.mcap"
    trunc.write_bytes(bag.read_bytes()[:cut])
    complete = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= cut]
    last_end = max(c.message_end_time for c in complete)
    with pytest.warns(McapTruncatedWarning, match=rf"read {len(complete)} complete chunk"):
        part = list(read_messages(trunc))
    expected = [m for m in recorded if m.log_time_ns <= last_end]
    assert part == expected

    # play (separate process) -> second recorder: byte-identical messages.
    replayed, _ = play_and_rerecord(launch, probe, bag, tmp_path / "sim_replay.mcap", 2.0,
                                    SIM_TOPICS)
    assert_replayed_byte_identical(recorded, replayed, SIM_TOPICS)
    assert len(by_topic(replayed)[cv.TOPIC_CLOCK]) > 10


def test_sim_time_recording_has_sim_log_times_and_rosbag2_metadata(
        launch: Any, tmp_path: Path) -> None:
    """With use_sim_time the log time is receipt on the sim clock (epoch: agv_sim's start,
    0 s), and the finished file's rosbag2 metadata says so and matches its contents."""
    bag = tmp_path / "simtime.mcap"
    sim = launch("agv_hw_sim", "agv_sim", params={"real_time_factor": 2.0})
    rec = start_recorder(launch, bag, "rec_simtime", use_sim_time=True, flush_period_s=0.5)
    wait_bag(bag, lambda ms: len(by_topic(ms)[cv.TOPIC_SCAN]) >= 30, 45.0, "30 scans")
    assert rec.stop() == 0
    sim.stop()
    recorded = list(read_messages(bag))
    got = by_topic(recorded)
    clock_ns = [conv.stamp_to_ns(deserialize(m).clock) for m in got[cv.TOPIC_CLOCK]]
    # Sim time counts from 0 at agv_sim's start: the whole recording is within its first
    # minutes (a system-clock log time would be ~1.7e18 ns).
    # Nothing is logged before the recorder's clock has its first /clock (it reads 0 then).
    assert 0 < recorded[0].log_time_ns <= recorded[-1].log_time_ns < 300 * 10**9
    assert clock_ns[-1] < 300 * 10**9
    step_ns = int(np.median(np.diff(clock_ns)))
    for t in (cv.TOPIC_SCAN, cv.TOPIC_JOINT_STATES, cv.TOPIC_GROUND_TRUTH):
        lag = np.array([m.log_time_ns - m.publish_time_ns for m in got[t]])
        # Receipt on the recorder's sim clock: at most one /clock step before the stamp (a
        # message can overtake the /clock that announces its time), else after it.
        # Callback time, so a start-up backlog shows as lag (measured: up to 0.8 s at the
        # start, then 0-55 ms); 2 s of sim time bounds it on a loaded machine.
        assert lag.min() >= -step_ns, (t, lag.min(), step_ns)
        assert lag.max() < 2_000_000_000, (t, lag.max())

    meta = read_bag_metadata(bag)
    assert meta is not None
    assert meta["custom_data"] == {"agv.log_time": "receipt", "agv.clock": "sim_time"}
    assert meta["message_count"] == len(recorded)
    assert meta["starting_time"]["nanoseconds_since_epoch"] == recorded[0].log_time_ns
    assert meta["duration"]["nanoseconds"] == recorded[-1].log_time_ns - recorded[0].log_time_ns
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in meta["topics_with_message_count"]}
    assert set(got) <= set(counts)  # plus subscribed topics without messages (/cmd_vel)
    assert counts == {t: len(got.get(t, [])) for t in counts}
    for t in meta["topics_with_message_count"]:
        tm = t["topic_metadata"]
        assert tm["type_description_hash"] == installed_type_hash(tm["type"]), tm["name"]
        assert tm["offered_qos_profiles"], tm["name"]  # the publishers' profiles, as offered
    scan_qos = next(t["topic_metadata"]["offered_qos_profiles"][0]
                    for t in meta["topics_with_message_count"]
                    if t["topic_metadata"]["name"] == cv.TOPIC_SCAN)
    assert scan_qos["reliability"] == "best_effort"


def test_sigkill_of_record_leaves_a_readable_file(launch: Any, tmp_path: Path) -> None:
    bag = tmp_path / "killed.mcap"
    launch("agv_hw_sim", "agv_sim", params={"real_time_factor": 2.0})
    flush_s = 1.0
    rec = start_recorder(launch, bag, "rec_kill", flush_period_s=flush_s)  # default 1 MiB chunks
    msgs = wait_bag(bag, lambda ms: len(by_topic(ms)[cv.TOPIC_SCAN]) >= 30, 45.0,
                    "30 scans in flushed chunks")
    assert msgs
    rec.kill()
    t_kill_ns = time.time_ns()
    assert rec.proc.returncode == -signal.SIGKILL
    with pytest.warns(McapTruncatedWarning, match="without a footer"):
        survived = list(read_messages(bag))
    assert len(survived) >= len(msgs)
    got = by_topic(survived)
    assert {cv.TOPIC_SCAN, cv.TOPIC_JOINT_STATES, cv.TOPIC_GROUND_TRUTH} <= set(got)
    # What is lost is the chunk being built: at most flush_period_s (+ a poll) of data.
    lost_s = (t_kill_ns - survived[-1].log_time_ns) * 1e-9
    assert 0.0 <= lost_s <= flush_s + 1.5, lost_s
    summary = bag_summary(bag)
    assert summary["truncated"] and summary["message_count"] == len(survived)
    print(f"\nSIGKILL: {len(survived)} messages survived, {lost_s:.2f} s lost "
          f"(flush_period_s={flush_s}), file {os.path.getsize(bag)} bytes")
