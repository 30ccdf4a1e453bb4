"""QoS profiles live in one place (agv_msgs_py.qos), one per topic."""

from __future__ import annotations


def test_qos_profiles_per_topic() -> None:
    from agv_msgs_py import conventions, qos

    assert qos.qos_for_topic(conventions.TOPIC_SCAN) is qos.SENSOR_QOS
    assert qos.qos_for_topic(conventions.TOPIC_CMD_VEL) is qos.RELIABLE_QOS
    assert qos.qos_for_topic(conventions.TOPIC_WORLD_MARKERS) is qos.LATCHED_QOS
    assert qos.LATCHED_QOS.depth == 1
    assert qos.with_depth(qos.LATCHED_QOS, 100).depth == 100
    assert not hasattr(conventions, "RELIABLE_QOS")  # one place: qos
