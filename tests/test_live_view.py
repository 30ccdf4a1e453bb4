"""The live view over the Foxglove WebSocket protocol: a client subscribes to /scan, /tf,
/slam/odom and every topic docs/foxglove_layout.json shows, of a running stack, and decodes
them; client publishing reaches ROS only on
/initialpose, and a refused, oversized or malformed client message is dropped and counted."""

from __future__ import annotations

import asyncio
import json
import re
import struct
import time
from typing import Any

import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.serialization import deserialize_message, serialize_message

from agv_hw_sim.live_view_core import ClientPublishGate, LiveViewConfig
from agv_msgs_py import conventions as cv
from agv_msgs_py.config import ConfigError
from agv_msgs_py.mcap_io import message_class
from agv_msgs_py.msg_definitions import dependencies_of
from tests.support.layout import layout_topics

SUBPROTOCOL = "foxglove.sdk.v1"
#: What the issue names, and what the layout draws (it works live when each is served).
WANTED = tuple(sorted({"/scan", "/tf", "/slam/odom"} | layout_topics()))
START_TIMEOUT_S = 30.0
#: The /tf children a client must see: ekf_slam's base_link, robot_state's wheels.
TF_CHILDREN = {"base_link", "left_wheel_link", "right_wheel_link"}


def test_the_gate_passes_initialpose_only_and_counts_what_it_drops() -> None:
    gate = ClientPublishGate(enabled=True, max_bytes=1000)
    assert gate.advertise(1, "/initialpose", "geometry_msgs/msg/PoseWithCovarianceStamped") is None
    assert gate.advertise(2, "/cmd_vel", "geometry_msgs/msg/Twist") == "topic_not_allowed"
    assert gate.advertise(3, "/initialpose", "geometry_msgs/msg/Pose") == "wrong_type"
    assert gate.check(1, 500) == ("/initialpose", None)
    assert gate.check(1, 1001) == ("/initialpose", "oversized")
    assert gate.check(2, 10) == ("/cmd_vel", "topic_not_allowed")
    assert gate.check(3, 10) == ("/initialpose", "wrong_type")
    assert gate.check(9, 10) == (None, "unknown_channel")
    gate.unadvertise(1)
    assert gate.check(1, 10) == (None, "unknown_channel")
    assert gate.dropped == {"publish_disabled": 0, "topic_not_allowed": 1, "wrong_type": 1,
                            "unknown_channel": 2, "oversized": 1, "malformed": 0}
    off = ClientPublishGate(enabled=False, max_bytes=1000)
    off.advertise(1, "/initialpose", "geometry_msgs/msg/PoseWithCovarianceStamped")
    assert off.check(1, 10) == ("/initialpose", "publish_disabled")


def test_the_server_listens_on_loopback_unless_told_otherwise() -> None:
    assert LiveViewConfig().loopback_only and LiveViewConfig().host == "127.0.0.1"
    assert not LiveViewConfig(host="0.0.0.0").loopback_only
    with pytest.raises(ConfigError, match="host"):
        LiveViewConfig(host="")
    assert LiveViewConfig().allow_client_publish is False


def initial_pose_cdr(x: float) -> bytes:
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = "map"
    msg.pose.pose.position.x = x
    msg.pose.pose.orientation.w = 1.0
    return bytes(serialize_message(msg))


async def client_session(port: int, deadline_s: float) -> dict[str, Any]:
    """Subscribe to WANTED, decode one message of each; publish the client messages."""
    import websockets

    got: dict[str, Any] = {}
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                                  max_size=None) as ws:
        channels: dict[str, dict[str, Any]] = {}
        subs: dict[int, str] = {}
        t_end = time.monotonic() + deadline_s
        tf_children: set[str] = set()  # /tf comes from robot_state (wheels) and ekf_slam
        while time.monotonic() < t_end and (len(got) < len(WANTED)
                                            or not tf_children >= TF_CHILDREN):
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except TimeoutError:
                continue
            if isinstance(raw, str):
                op = json.loads(raw)
                if op.get("op") == "advertise":
                    new = [c for c in op["channels"] if c["topic"] in WANTED]
                    for c in new:
                        channels[c["topic"]] = c
                        subs[len(subs) + 1] = c["topic"]
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": sid, "channelId": channels[t]["id"]}
                            for sid, t in subs.items() if t in {c["topic"] for c in new}]}))
                continue
            if raw[0] != 0x01:
                continue
            sid, _log_ns = struct.unpack_from("<IQ", raw, 1)
            topic = subs[sid]
            ch = channels[topic]
            assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg"
            # the .msg text with its dependencies' definitions appended (rosbag2's form)
            assert ("MSG: " in ch["schema"]) == bool(dependencies_of(ch["schemaName"]))
            msg = deserialize_message(raw[13:], message_class(ch["schemaName"]))
            got.setdefault(topic, msg)
            if topic == "/tf":
                tf_children |= {t.child_frame_id for t in msg.transforms}
        got["_tf_children"] = tf_children
        got["_channels"] = channels
        # client publishing: one good /initialpose, one on a topic not allowed, one
        # malformed, one oversized
        await ws.send(json.dumps({"op": "advertise", "channels": [
            {"id": 1, "topic": "/initialpose", "encoding": "cdr",
             "schemaName": "geometry_msgs/msg/PoseWithCovarianceStamped"},
            {"id": 2, "topic": "/cmd_vel", "encoding": "cdr",
             "schemaName": "geometry_msgs/msg/Twist"}]}))
        await asyncio.sleep(0.5)
        await ws.send(b"\x01" + struct.pack("<I", 1) + initial_pose_cdr(1.25))
        await ws.send(b"\x01" + struct.pack("<I", 2) + b"\x00\x01\x00\x00" + bytes(48))
        await ws.send(b"\x01" + struct.pack("<I", 1) + b"\x00\x01\x00\x00garbage")
        await ws.send(b"\x01" + struct.pack("<I", 1) + b"\x00\x01\x00\x00" + bytes(70_000))
        await asyncio.sleep(1.0)
    return got


@pytest.mark.integration
def test_a_foxglove_client_sees_the_stack_and_may_publish_only_initialpose(
        launch: Any, probe: Any) -> None:
    from geometry_msgs.msg import Twist

    probe.watch(cv.TOPIC_INITIAL_POSE, PoseWithCovarianceStamped)
    probe.watch(cv.TOPIC_CMD_VEL, Twist)
    launch("agv_hw_sim", "agv_sim", params={"real_time_factor": 1.0})
    launch("agv_slam", "landmark_detector")
    launch("agv_slam", "ekf_slam")
    launch("agv_hw_sim", "robot_state")
    # /reference_path and /tracking_error; its commands go elsewhere (the AGV stands): this
    # test checks that nothing from the client reaches /cmd_vel
    launch("agv_control", "backstepping_tracker",
           params={"use_sim_time": True, "pose_topic": cv.TOPIC_GROUND_TRUTH,
                   "estimator_status_topic": ""}, remaps={"cmd_vel": "/tracker/cmd_vel"})
    view = launch("agv_hw_sim", "live_view", params={"port": 0, "allow_client_publish": True})
    probe.wait_for(lambda: "live view on ws://" in view.log_text(), START_TIMEOUT_S,
                   "the live view's start-up line")
    m = re.search(r"live view on ws://127\.0\.0\.1:(\d+)", view.log_text())
    assert m, view.log_text()
    # the channels exist before the client connects: it gets them in the first advertise (a
    # channel advertised while a client subscribes to another was refused as "unknown
    # channel" once in a loaded CI run: the server's race, not what this test is about)
    for topic in WANTED:
        probe.wait_for(lambda t=topic: f"serving {t} [" in view.log_text(), START_TIMEOUT_S,
                       f"the live view's {topic} channel")
    # the probe knows the live view's /initialpose publisher before a client publishes on it
    probe.wait_for(lambda: probe.node.count_publishers(cv.TOPIC_INITIAL_POSE) > 0,
                   START_TIMEOUT_S, "the live view's /initialpose publisher")
    got = asyncio.run(client_session(int(m.group(1)), 40.0))
    assert set(WANTED) <= set(got), (sorted(got), view.log_text()[-2000:])
    assert len(got["/scan"].ranges) == 361 and got["/scan"].header.frame_id == "laser"
    assert got["_tf_children"] >= TF_CHILDREN
    assert (got["/slam/odom"].header.frame_id, got["/slam/odom"].child_frame_id) == (
        "map", "base_link")
    assert got[cv.TOPIC_ROBOT_DESCRIPTION].data.startswith("<?xml")  # the layout's URDF layer
    assert len(got[cv.TOPIC_REFERENCE_PATH].poses) > 100
    # the good /initialpose reached ROS, decoded; nothing reached /cmd_vel from the client
    poses = probe.wait_for_count(cv.TOPIC_INITIAL_POSE, 1, 10.0)
    assert [p.pose.pose.position.x for p in poses] == [1.25]
    log = view.log_text()
    assert "[topic_not_allowed]" in log and "[malformed]" in log and "[oversized]" in log, log
    assert probe.messages(cv.TOPIC_CMD_VEL) == []
    assert view.alive
