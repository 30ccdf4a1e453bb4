"""Raw subscriptions: a node takes a topic's serialized bytes and reads them with the CDR codec.

rclpy's executor converts every message it takes into Python objects (``*_convert_to_py``)
before the callback sees it; a subscription created with ``raw=True`` hands over the
bytes instead, and :mod:`agv_msgs_py.cdr` reads the few fields a node uses straight into
numpy. :class:`RawReader` does that with a fallback: bytes the fast decoder does not
handle (:class:`~agv_msgs_py.cdr.CdrError`: another encapsulation, a layout it does not
expect) go through ``rclpy.serialization.deserialize_message`` and a conversion to the
same view, counted and warned about (throttled); the node never crashes on them. The
measurements: ``docs/design.md`` (I/O of the robot nodes).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Generic, TypeVar

from rclpy.serialization import deserialize_message

from agv_msgs_py.cdr import CdrError
from agv_msgs_py.node_runtime import ThrottledWarner

T = TypeVar("T")


class RawReader(Generic[T]):
    """Serialized messages of one topic → ``T``: ``decode(bytes)``, else ``convert`` of
    rclpy's message.

    ``fallbacks`` counts the messages rclpy decoded, ``undecodable`` those neither could
    read (the call returns None for them; the caller drops the message).
    """

    def __init__(self, warner: ThrottledWarner, topic: str, msg_type: type,
                 decode: Callable[[bytes], T], convert: Callable[[Any], T]) -> None:
        self.topic = topic
        self.fallbacks = 0
        self.undecodable = 0
        self._warner = warner
        self._msg_type = msg_type
        self._decode = decode
        self._convert = convert

    def __call__(self, data: bytes) -> T | None:
        try:
            return self._decode(data)
        except CdrError as exc:
            reason = str(exc)
        self.fallbacks += 1
        self._warner.warn(f"cdr_fallback {self.topic}", f"{self.topic}: {reason}: decoded "
                          "with rclpy instead")
        try:
            return self._convert(deserialize_message(data, self._msg_type))
        except Exception as exc:  # bytes of the topic's type that rclpy refuses
            self.undecodable += 1
            self._warner.warn(f"undecodable {self.topic}", f"{self.topic}: dropped a message "
                              f"rclpy cannot read either ({type(exc).__name__}: {exc})")
            return None
