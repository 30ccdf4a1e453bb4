"""Fixtures for topic-level tests: a reserved ROS domain, a probe node, node processes."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

# Loopback only, for this process and every process it starts (set before rclpy.init).
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from domain_coordinator import domain_id as reserve_domain_id  # noqa: E402
from domain_coordinator.impl import default_selector  # noqa: E402

from tests.ros_harness import NodeProcess, TopicProbe  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]


#: One domain_coordinator selector for the whole session: domain IDs 1..100 in turn. Its
#: ``domain_id()`` makes a fresh selector, starting at 1, for every reservation, so every
#: test got domain 1 and met the DDS state the previous test left there (participant ports
#: and shared-memory segments of killed processes), which delayed discovery between a new
#: probe and a new agv_sim by seconds (1 run in 4 of three test files in a row).
_DOMAINS = default_selector()


@pytest.fixture
def ros_domain() -> Iterator[int]:
    """A ROS_DOMAIN_ID reserved for this test (domain_coordinator), exported to children."""
    with reserve_domain_id(_DOMAINS) as did:
        old = os.environ.get("ROS_DOMAIN_ID")
        os.environ["ROS_DOMAIN_ID"] = str(did)
        try:
            yield did
        finally:
            if old is None:
                os.environ.pop("ROS_DOMAIN_ID", None)
            else:
                os.environ["ROS_DOMAIN_ID"] = old


@pytest.fixture
def probe(ros_domain: int) -> Iterator[TopicProbe]:
    """A recording rclpy node in the test's domain."""
    p = TopicProbe(ros_domain)
    try:
        yield p
    finally:
        p.close()


@pytest.fixture
def launch(ros_domain: int, tmp_path: Path, request: pytest.FixtureRequest
           ) -> Iterator[Callable[..., NodeProcess]]:
    """Factory: ``launch(pkg, exe, params={...}, remaps={...})`` → NodeProcess.

    Every process is stopped (SIGINT, then SIGKILL) at teardown; logs of a failed
    test are printed.
    """
    procs: list[NodeProcess] = []

    def _launch(package: str, executable: str, **kwargs: Any) -> NodeProcess:
        p = NodeProcess(package, executable, domain_id=ros_domain, log_dir=tmp_path, **kwargs)
        procs.append(p)
        return p

    yield _launch
    for p in reversed(procs):
        p.stop()
    rep = getattr(request.node, "rep_call", None)
    if rep is not None and rep.failed:
        for p in procs:
            print(f"----- log of {p.name} -----\n{p.log_text()[-4000:]}")


#: xdist group of the tests that run a whole stack in real time (marked integration and
#: slow): they run one after the other on one worker, first, so that no two of them share the
#: 2 cores; every other module is a group of its own (its module fixtures built once) on the
#: other workers. Without xdist (-n 0) the order is the same and nothing else changes.
STACK_GROUP = "stack"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    def heavy(item: pytest.Item) -> bool:
        return (item.get_closest_marker("integration") is not None
                and item.get_closest_marker("slow") is not None)

    for item in items:
        group = STACK_GROUP if heavy(item) else item.nodeid.split("::", 1)[0]
        item.add_marker(pytest.mark.xdist_group(group))
    items.sort(key=lambda it: not heavy(it))  # stable: the stack group first


@pytest.hookimpl(tryfirst=True, hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: Any) -> Iterator[None]:
    outcome = yield
    rep = outcome.get_result()
    setattr(item, "rep_" + rep.when, rep)


def pytest_terminal_summary(terminalreporter: Any) -> None:
    """Why each rerun test failed the first time (pytest-rerunfailures shows only that it
    was rerun): the crash line, so flaky tests leave a trace in CI logs."""
    reruns = terminalreporter.stats.get("rerun", [])
    if not reruns:
        return
    terminalreporter.section("why tests were rerun")
    for rep in reruns:
        crash = getattr(rep.longrepr, "reprcrash", None)
        why = crash.message if crash is not None else str(rep.longrepr).splitlines()[-1:]
        terminalreporter.line(f"{rep.nodeid} ({rep.when}): {str(why)[:600]}")
