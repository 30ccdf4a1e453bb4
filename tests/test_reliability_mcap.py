"""Bad MCAP files for ``play`` and ``slam_offline`` (real executables), and SIGKILL of ``record``.

Design notes: ``docs/design.md`` (tests/test_reliability_mcap.py).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import time
import warnings
from pathlib import Path
from typing import Any

import pytest
from geometry_msgs.msg import PoseArray
from mcap.writer import Writer
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from agv_msgs_py import conventions as cv
from agv_msgs_py.conversions import make_header, make_joint_state, make_landmark_array, stamp_to_ns
from agv_msgs_py.mcap_io import McapTruncatedWarning, McapWriter, bag_summary, read_messages
from agv_msgs_py.ros_run import loopback_environment, resolve_executable

pytestmark = pytest.mark.integration

START_TIMEOUT_S = 30.0
SEC = 1_000_000_000
NAMES = [cv.LEFT_WHEEL_JOINT, cv.RIGHT_WHEEL_JOINT]


def good_bag(path: Path, seconds: float = 4.0) -> None:
    """Joint states (50 Hz) and empty landmark sets (25 Hz) of a straight drive, small chunks."""
    with McapWriter(path, chunk_size=4096) as w:
        for i in range(int(seconds * 50)):
            t = SEC + i * 20_000_000
            w.write_message(cv.TOPIC_JOINT_STATES,
                            make_joint_state(t, NAMES, [0.1 * i, 0.1 * i], [5.0, 5.0]), t)
            if i % 2 == 0:
                w.write_message(cv.TOPIC_LANDMARKS, make_landmark_array(
                    make_header(t, cv.FRAME_LASER), []), t)


def schema_bag(path: Path, schema: tuple[str, str] | None) -> None:
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(schema[0], schema[1], b"string data\n") if schema else 0
        for topic in (cv.TOPIC_JOINT_STATES, cv.TOPIC_LANDMARKS):
            cid = w.register_channel(topic, "cdr", sid)
            w.add_message(cid, log_time=SEC, data=serialize_message(String(data="x")),
                          publish_time=SEC)
        w.finish()


def bad_files(tmp: Path) -> dict[str, tuple[Path, str]]:
    """name -> (file, words of the one-line error)."""
    good = tmp / "good.mcap"
    good_bag(good)
    (tmp / "empty.mcap").write_bytes(b"")
    (tmp / "garbage.mcap").write_bytes(os.urandom(3000))
    head = good.read_bytes()
    (tmp / "header_only.mcap").write_bytes(head[:40])
    schema_bag(tmp / "alien.mcap", ("alien_msgs/msg/Probe", "ros2msg"))
    schema_bag(tmp / "noschema.mcap", None)
    return {"missing": (tmp / "missing.mcap", "no such file"),
            "empty": (tmp / "empty.mcap", "empty"),
            "garbage": (tmp / "garbage.mcap", "not an MCAP file"),
            "header_only": (tmp / "header_only.mcap", ""),
            "unknown_type": (tmp / "alien.mcap", "alien_msgs/msg/Probe"),
            "no_schema": (tmp / "noschema.mcap", "schema")}


def truncated_copy(tmp: Path) -> tuple[Path, int]:
    """The good bag cut in the middle; returns it and its number of readable messages."""
    good = tmp / "good.mcap"
    if not good.exists():
        good_bag(good)
    data = good.read_bytes()
    cut = tmp / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.55)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", McapTruncatedWarning)
        n = sum(1 for m in read_messages(cut) if m.topic == cv.TOPIC_JOINT_STATES)
    return cut, n


def slam_offline(args: list[str]) -> subprocess.CompletedProcess[str]:
    exe = resolve_executable("agv_slam", "slam_offline")
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=120,
                          env=loopback_environment(domain_id=int(os.environ.get(
                              "ROS_DOMAIN_ID", "0"))))


@pytest.mark.parametrize("case", ["missing", "empty", "garbage", "header_only", "unknown_type",
                                  "no_schema"])
def test_slam_offline_refuses_bad_files_in_one_line(ros_domain: int, tmp_path: Path,
                                                    case: str) -> None:
    path, why = bad_files(tmp_path)[case]
    res = slam_offline([str(path), str(tmp_path / "out.mcap")])
    err = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode == 1, (res.stdout, res.stderr)
    errors = [ln for ln in err if ln.startswith("slam_offline: error:")]
    assert len(errors) == 1 and why in errors[0], res.stderr
    assert "Traceback" not in res.stderr


def test_slam_offline_processes_the_readable_prefix_of_a_truncated_bag(ros_domain: int,
                                                                       tmp_path: Path) -> None:
    cut, n = truncated_copy(tmp_path)
    assert 0 < n < 200
    out = tmp_path / "out.mcap"
    res = slam_offline([str(cut), str(out)])
    assert res.returncode == 0, res.stderr
    assert "truncated" in res.stderr.lower() or "footer" in res.stderr.lower(), res.stderr
    odo = [m for m in read_messages(out) if m.topic == cv.TOPIC_SLAM_ODOM]
    stamps = {m.publish_time_ns for m in odo}
    # an estimate for every readable joint state, none beyond the readable prefix
    assert {SEC + i * 20_000_000 for i in range(n)} <= stamps
    assert max(stamps) == SEC + (n - 1) * 20_000_000


@pytest.mark.parametrize("case", ["empty", "header_only", "unknown_type", "no_schema"])
def test_play_refuses_bad_files_in_one_line(launch: Any, tmp_path: Path, case: str) -> None:
    path, why = bad_files(tmp_path)[case]  # missing and garbage: test_record_play.py
    proc = launch("agv_hw_sim", "play", params={"input": str(path), "start_delay_s": 0.0})
    assert proc.proc.wait(timeout=START_TIMEOUT_S) == 1
    log = proc.log_text()
    errors = [ln for ln in log.splitlines() if "error" in ln.lower()]
    assert len(errors) == 1 and why in errors[0], log
    assert "Traceback" not in log


def test_play_plays_the_readable_prefix_of_a_truncated_bag(launch: Any, probe: Any,
                                                           tmp_path: Path) -> None:
    cut, n = truncated_copy(tmp_path)
    probe.watch(cv.TOPIC_JOINT_STATES, JointState)
    probe.watch(cv.TOPIC_LANDMARKS, PoseArray)
    proc = launch("agv_hw_sim", "play", params={"input": str(cut), "rate": 4.0,
                                                "wait_for_subscribers": True,
                                                "start_delay_s": 0.5})
    assert proc.proc.wait(timeout=START_TIMEOUT_S) == 0, proc.log_text()
    probe.wait_for_count(cv.TOPIC_JOINT_STATES, n, 10.0)
    got = probe.messages(cv.TOPIC_JOINT_STATES)
    assert len(got) == n
    assert [stamp_to_ns(m.header.stamp) for m in got] == [SEC + i * 20_000_000 for i in range(n)]
    log = proc.log_text()
    assert "[WARN]" in log and "readable part" in log


@pytest.mark.slow
def test_sigkill_of_record_at_the_defaults_loses_at_most_the_flush_period(
        launch: Any, probe: Any, tmp_path: Path) -> None:
    """Worst case: killed just before the periodic flush; every older message survives."""
    bag = tmp_path / "killed.mcap"
    flush_s = 5.0  # the default flush_period_s; chunk_size_bytes is the default 1 MiB
    probe.watch(cv.TOPIC_JOINT_STATES, JointState)
    launch("agv_hw_sim", "agv_sim", params={"real_time_factor": 1.0, "publish_clock": False})
    # the probe listens before the recorder starts: its first joint state then precedes the
    # bag's, and the comparison below spans the whole flushed part
    probe.wait_for(lambda: bool(probe.messages(cv.TOPIC_JOINT_STATES)), 30.0,
                   "the probe receiving /joint_states")
    rec = launch("agv_hw_sim", "record", params={"output": str(bag),
                                                 "topics": [cv.TOPIC_JOINT_STATES,
                                                            cv.TOPIC_SCAN,
                                                            cv.TOPIC_GROUND_TRUTH]})
    # wait for two periodic flushes in a row (size changes > 2 s apart; the header and
    # channel records come in a burst at the start): then the flush phase is known and the
    # bag holds a whole flush period of data after the first chunk, whenever the recorder's
    # subscriptions matched (one size change after the burst once left 47 stamps, < 100)
    sizes: list[tuple[float, int]] = []
    deadline = time.monotonic() + 60.0
    while len(sizes) < 3 or min(sizes[-1][0] - sizes[-2][0], sizes[-2][0] - sizes[-3][0]) < 2.0:
        assert time.monotonic() < deadline, f"no periodic flushes seen: {sizes[-3:]}"
        size = bag.stat().st_size if bag.exists() else 0
        if not sizes or size != sizes[-1][1]:
            sizes.append((time.monotonic(), size))
        time.sleep(0.02)
    t_flush = sizes[-1][0]
    period = sizes[-1][0] - sizes[-2][0]
    # kill 0.25 s before the next flush is due
    while time.monotonic() < t_flush + period - 0.25:
        time.sleep(0.01)
    rec.kill()
    t_kill_ns = time.time_ns()
    assert rec.proc.returncode == -signal.SIGKILL
    with pytest.warns(McapTruncatedWarning):
        survived = list(read_messages(bag))
    js = [m for m in survived if m.topic == cv.TOPIC_JOINT_STATES]
    assert js
    lost_s = (t_kill_ns - survived[-1].log_time_ns) * 1e-9
    # nothing missing before the last complete chunk: the probe's joint states up to the
    # last recorded stamp all are in the bag (reliable QoS on both sides)
    last_stamp = max(m.publish_time_ns for m in js)
    seen = [stamp_to_ns(m.header.stamp) for m in probe.messages(cv.TOPIC_JOINT_STATES)]
    first_stamp = max(min(m.publish_time_ns for m in js), seen[0])  # both were listening
    expected = [s for s in seen if first_stamp <= s <= last_stamp]
    assert len(expected) > 100
    assert sorted(m.publish_time_ns for m in js if m.publish_time_ns >= first_stamp) == expected
    summary = bag_summary(bag)
    assert summary["truncated"] and summary["message_count"] == len(survived)
    raw = sum(len(m.data) for m in survived)
    dur = (survived[-1].log_time_ns - survived[0].log_time_ns) * 1e-9
    fill_s = (1 << 20) / (raw / dur)
    print(f"\nrecord SIGKILL at the defaults: flush period seen {period:.2f} s; "
          f"{len(survived)} messages survived, last {lost_s:.2f} s lost; sim data "
          f"{raw / dur / 1024:.0f} KiB/s -> a 1 MiB chunk fills in {fill_s:.1f} s")
    assert 0.0 <= lost_s <= min(flush_s, fill_s) + 0.6, lost_s
    assert period == pytest.approx(flush_s, abs=0.6) or period < flush_s  # chunk full first
    assert math.isfinite(lost_s)
