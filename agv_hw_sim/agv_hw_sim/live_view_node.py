"""``live_view``: the stack's topics served live over the Foxglove WebSocket protocol.

Open ``ws://127.0.0.1:8765`` in Foxglove (Open connection → Foxglove WebSocket) and the
layout ``docs/foxglove_layout.json``. Every discovered topic is advertised as a channel
(CDR, with the ``ros2msg`` schema text the recorder writes); a ROS subscription is made
only while a client subscribes to the channel (raw bytes, passed through), so the node costs
nothing with no viewer. Client publishing follows :mod:`agv_hw_sim.live_view_core`: off
unless ``allow_client_publish``, then ``/initialpose`` only, size-bounded and decoded before
it is published; a refused or malformed message is dropped with a counted warning.
foxglove-sdk calls the listener from its own thread: requests are queued and served on the
node's executor thread.
"""

from __future__ import annotations

import functools
import queue
import time
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from agv_hw_sim.live_view_core import CLIENT_TOPICS, ClientPublishGate, LiveViewConfig
from agv_hw_sim.record_core import topics_to_record
from agv_hw_sim.record_node import subscription_qos
from agv_msgs_py.mcap_io import McapError, message_class
from agv_msgs_py.msg_definitions import MessageDefinitionError, message_definition
from agv_msgs_py.node_runtime import ThrottledWarner, run_node
from agv_msgs_py.parameters import ConfigBinding
from agv_msgs_py.qos import qos_for_topic

NODE_NAME = "live_view"


class LiveViewNode(Node):
    """A Foxglove WebSocket server over the ROS graph (foxglove-sdk)."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        import foxglove

        self._fg = foxglove
        self._binding = ConfigBinding(self, LiveViewConfig)
        cfg = self.cfg = self._binding.config
        self._warn = ThrottledWarner(self)
        self._wanted = tuple(self.resolve_topic_name(t) for t in cfg.topics)
        self._channels: dict[str, Any] = {}  # topic -> foxglove.Channel
        self._types: dict[str, str] = {}
        self._skipped: set[str] = set()
        self._subs: dict[str, Any] = {}
        self._subscribers: dict[str, int] = {}  # topic -> clients subscribed
        self._requests: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self.gate = ClientPublishGate(cfg.allow_client_publish, cfg.max_client_message_bytes)
        self._client_pubs = {
            topic: self.create_publisher(message_class(type_name), topic, qos_for_topic(topic))
            for topic, type_name in CLIENT_TOPICS.items()} if cfg.allow_client_publish else {}
        caps = [foxglove.Capability.ClientPublish] if cfg.allow_client_publish else []
        if not cfg.loopback_only:
            self.get_logger().warning(
                f"[exposed] the live view listens on {cfg.host}: anyone who reaches it sees "
                "the robot's topics" + (" and may publish /initialpose"
                                        if cfg.allow_client_publish else ""))
        self.server = foxglove.start_server(
            name="agv_stack", host=cfg.host, port=cfg.port, capabilities=caps,
            supported_encodings=["cdr"], server_listener=_Listener(self._requests))
        self._discover()
        self.create_timer(0.05, self._serve_requests,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.create_timer(cfg.discovery_period_s, self._discover,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"live view on ws://{cfg.host}:{self.server.port} (Foxglove: open connection -> "
            f"Foxglove WebSocket); client publishing "
            f"{'on: ' + ', '.join(CLIENT_TOPICS) if cfg.allow_client_publish else 'off'}")

    # --- channels ----------------------------------------------------------------
    def _discover(self) -> None:
        graph = self.get_topic_names_and_types()
        new = topics_to_record(graph, self._wanted, self.cfg.exclude_topics,
                               set(self._channels) | self._skipped)
        for topic, type_name in new:
            try:
                message_class(type_name)
                schema = message_definition(type_name).encode("utf-8")
            except (McapError, MessageDefinitionError, OSError) as exc:
                self._skipped.add(topic)
                self._warn.warn("unknown_type", f"not serving {topic}: {exc}")
                continue
            self._types[topic] = type_name
            self._channels[topic] = self._fg.Channel(
                topic, message_encoding="cdr",
                schema=self._fg.Schema(name=type_name, encoding="ros2msg", data=schema))
            self.get_logger().info(f"serving {topic} [{type_name}]")

    def _subscribe(self, topic: str) -> None:
        if topic in self._subs or topic not in self._types:
            return
        offered = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
        qos = subscription_qos(topic, offered)
        self._subs[topic] = self.create_subscription(
            message_class(self._types[topic]), topic, functools.partial(self._on_message, topic),
            qos, raw=True)

    def _unsubscribe(self, topic: str) -> None:
        sub = self._subs.pop(topic, None)
        if sub is not None:
            self.destroy_subscription(sub)

    def _on_message(self, topic: str, data: bytes) -> None:
        ch = self._channels.get(topic)
        if ch is not None:  # log time: the node's clock (sim time in the stack), else wall
            ch.log(data, log_time=self.get_clock().now().nanoseconds or time.time_ns())

    # --- requests from the server's thread ----------------------------------------
    def _serve_requests(self) -> None:
        while True:
            try:
                kind, arg = self._requests.get_nowait()
            except queue.Empty:
                return
            if kind == "subscribe":
                self._subscribers[arg] = self._subscribers.get(arg, 0) + 1
                self._subscribe(arg)
            elif kind == "unsubscribe":
                self._subscribers[arg] = max(0, self._subscribers.get(arg, 0) - 1)
                if not self._subscribers[arg]:
                    self._unsubscribe(arg)
            elif kind == "advertise":
                cid, topic, schema = arg
                cause = self.gate.advertise(cid, topic, schema)
                if cause is not None:
                    self._warn.warn(cause, f"client channel {topic} [{schema}]: its messages "
                                           f"will be dropped ({cause})")
            elif kind == "unadvertise":
                self.gate.unadvertise(arg)
            elif kind == "data":
                self._on_client_data(*arg)

    def _on_client_data(self, channel_id: int, data: bytes) -> None:
        topic, cause = self.gate.check(channel_id, len(data))
        if cause is None and topic is not None:
            try:
                msg = deserialize_message(data, message_class(CLIENT_TOPICS[topic]))
            except Exception as exc:  # noqa: BLE001 - any decoding failure: drop it
                cause = self.gate.drop("malformed")
                self._warn.warn(cause, f"a client message on {topic} does not decode: {exc}")
                return
            self._client_pubs[topic].publish(msg)
            self.gate.accepted += 1
            return
        self._warn.warn(str(cause), f"dropped a client message on {topic or channel_id} "
                                    f"({cause}; {sum(self.gate.dropped.values())} so far)")

    def destroy_node(self) -> None:
        self.server.stop()
        super().destroy_node()


class _Listener:
    """foxglove-sdk's ServerListener: forwards what clients do to the node's queue."""

    def __init__(self, requests: queue.SimpleQueue[tuple[str, Any]]) -> None:
        self._q = requests

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self._q.put(("subscribe", channel.topic))

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self._q.put(("unsubscribe", channel.topic))

    def on_client_advertise(self, client: Any, channel: Any) -> None:
        self._q.put(("advertise", (channel.id, channel.topic, channel.schema_name)))

    def on_client_unadvertise(self, client: Any, client_channel_id: int) -> None:
        self._q.put(("unadvertise", client_channel_id))

    def on_message_data(self, client: Any, client_channel_id: int, data: bytes) -> None:
        self._q.put(("data", (client_channel_id, bytes(data))))


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ros2 run agv_hw_sim live_view``."""
    return run_node(LiveViewNode, executable=NODE_NAME, configs=[LiveViewConfig], argv=argv,
                    description=__doc__ or "")


if __name__ == "__main__":
    raise SystemExit(main())
