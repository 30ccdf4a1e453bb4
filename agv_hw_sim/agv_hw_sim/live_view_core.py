"""The live view's rules, pure: its parameters and which client messages reach the robot.

The ``live_view`` node serves the stack's topics over the Foxglove WebSocket protocol
(foxglove-sdk): CDR bytes as received, with the ``ros2msg`` schema text the recorder writes.
It is a control surface of a moving machine, so the defaults are closed: it listens on the
loopback address, client publishing is off, and when it is on a client message is passed to
ROS only on :data:`CLIENT_TOPICS` (``/initialpose``, ``/goal_path``), with the type advertised there, within a size bound and
decodable; everything else is dropped and counted by cause (:class:`ClientPublishGate`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from agv_msgs_py.config import ConfigError, param, validate_fields
from agv_msgs_py.conventions import TOPIC_GOAL_PATH, TOPIC_INITIAL_POSE

#: Topics a client may publish on, with their one accepted type.
CLIENT_TOPICS: dict[str, str] = {
    TOPIC_INITIAL_POSE: "geometry_msgs/msg/PoseWithCovarianceStamped",
    TOPIC_GOAL_PATH: "nav_msgs/msg/Path",
}
#: Addresses that keep the server on this machine.
LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost", "::1"})
#: The causes a client message is dropped for (counted in :attr:`ClientPublishGate.dropped`).
DROP_CAUSES = ("publish_disabled", "topic_not_allowed", "wrong_type", "unknown_channel",
               "oversized", "malformed")


@dataclass(frozen=True)
class LiveViewConfig:
    """Parameters of the ``live_view`` node."""

    host: str = param("127.0.0.1", "Address the WebSocket server listens on (loopback by "
                                   "default; any other is warned about at start-up)",
                      read_only=True)
    port: int = param(8765, "TCP port of the server (0 = any free port, logged)", min=0,
                      max=65535, read_only=True)
    topics: tuple[str, ...] = param((), "Topics served (empty = every topic discovered)",
                                    read_only=True)
    exclude_topics: tuple[str, ...] = param(("/rosout", "/parameter_events"),
                                            "Topics never served", read_only=True)
    allow_client_publish: bool = param(
        False, "Let clients publish on /initialpose and /goal_path (and nothing else); off by default",
        read_only=True)
    max_client_message_bytes: int = param(
        65536, "A client message longer than this is dropped [bytes]", min=64,
        max=16 * 1024 * 1024, read_only=True)
    discovery_period_s: float = param(0.5, "Period of the topic-graph poll (wall clock) [s]",
                                      min=0.05, max=60.0, read_only=True)

    def __post_init__(self) -> None:
        validate_fields(self)
        if not self.host:
            raise ConfigError("host", "must not be empty")

    @property
    def loopback_only(self) -> bool:
        """True when the server is reachable from this machine only."""
        return self.host in LOOPBACK_HOSTS


@dataclass
class ClientPublishGate:
    """Decides, per client message, whether it reaches ROS; counts what it drops."""

    enabled: bool
    max_bytes: int
    #: client channel id → (topic, schema name) as the client advertised it.
    channels: dict[int, tuple[str, str]] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(DROP_CAUSES, 0))
    accepted: int = 0

    def advertise(self, channel_id: int, topic: str, schema_name: str) -> str | None:
        """A client channel; returns why its messages will be dropped, or None."""
        self.channels[channel_id] = (topic, schema_name)
        return self._refusal(topic, schema_name)

    def unadvertise(self, channel_id: int) -> None:
        self.channels.pop(channel_id, None)

    def _refusal(self, topic: str, schema_name: str) -> str | None:
        if not self.enabled:
            return "publish_disabled"
        if topic not in CLIENT_TOPICS:
            return "topic_not_allowed"
        if schema_name != CLIENT_TOPICS[topic]:
            return "wrong_type"
        return None

    def check(self, channel_id: int, size_bytes: int) -> tuple[str | None, str | None]:
        """(topic, None) when a message of ``size_bytes`` on ``channel_id`` may be decoded
        and published, else (topic or None, the cause it was dropped for, counted)."""
        known = self.channels.get(channel_id)
        if known is None:
            return None, self.drop("unknown_channel")
        topic, schema = known
        cause = self._refusal(topic, schema)
        if cause is None and size_bytes > self.max_bytes:
            cause = "oversized"
        if cause is not None:
            return topic, self.drop(cause)
        return topic, None

    def drop(self, cause: str) -> str:
        """Count one message dropped for ``cause`` (one of :data:`DROP_CAUSES`)."""
        self.dropped[cause] += 1
        return cause
