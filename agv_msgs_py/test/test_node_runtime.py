"""SimClockWatchdog's timing on a stand-in node and a hand-set monotonic clock."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import pytest

from agv_msgs_py import node_runtime
from agv_msgs_py.node_runtime import SimClockWatchdog


class FakeNode:
    """What the watchdog uses of a Node: use_sim_time, the clock, the logger, a timer."""

    def __init__(self) -> None:
        self.ros_ns = 0
        self.warnings: list[str] = []
        self.infos: list[str] = []

    def get_parameter(self, name: str) -> Any:
        assert name == "use_sim_time"
        return SimpleNamespace(value=True)

    def get_clock(self) -> Any:
        return SimpleNamespace(now=lambda: SimpleNamespace(nanoseconds=self.ros_ns))

    def get_logger(self) -> Any:
        return SimpleNamespace(warning=self.warnings.append, info=self.infos.append)

    def create_timer(self, period_s: float, callback: Any, clock: Any = None) -> None:
        return None


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    now = [100.0]
    monkeypatch.setattr(node_runtime.time, "monotonic", lambda: now[0])
    return now


def run(dog: SimClockWatchdog, clock: list[float], seconds: float, node: FakeNode,
        tick_ns: int = 0) -> None:
    """Check every 1 s (the stall_s / 2 timer) for ``seconds``; /clock advances by ``tick_ns``."""
    for _ in range(int(seconds)):
        clock[0] += 1.0
        node.ros_ns += tick_ns
        dog._check()


def test_no_clock_yet_is_waited_for_start_grace_then_warned(clock: list[float]) -> None:
    node = FakeNode()
    dog = SimClockWatchdog(node, stall_s=2.0, start_grace_s=10.0)  # type: ignore[arg-type]
    run(dog, clock, 10, node)  # first check at +1 s: 9 s without /clock
    assert node.warnings == []
    run(dog, clock, 2, node)
    assert len(node.warnings) == 1 and "never received" in node.warnings[0]


def test_a_clock_that_stops_is_warned_after_stall_s(clock: list[float]) -> None:
    node = FakeNode()
    dog = SimClockWatchdog(node, stall_s=2.0, start_grace_s=10.0)  # type: ignore[arg-type]
    run(dog, clock, 5, node, tick_ns=10**9)
    assert node.warnings == []
    run(dog, clock, 1, node)
    assert node.warnings == []  # 1 s without a new /clock
    run(dog, clock, 1, node)
    assert len(node.warnings) == 1 and "no new /clock for 2.0 s" in node.warnings[0]
    run(dog, clock, 1, node, tick_ns=10**9)
    assert dog.stalls == 1 and any("resumed" in m for m in node.infos)
