"""Ctrl-C ends a node's spin through rclpy's shutdown, never in the middle of a callback.

A node process (``run_node``) runs a timer whose callback takes ~20 ms of pure Python
between two counter updates, the way an MCAP write or a filter update is a sequence of
statements that must not be cut. SIGINT sent at random moments must leave the two counters
equal when the node is destroyed, and the process must exit 0.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

NODE = textwrap.dedent("""
    import sys, time
    from rclpy.node import Node
    from agv_msgs_py.node_runtime import run_node

    class Busy(Node):
        def __init__(self):
            super().__init__("busy")
            self.started = self.finished = 0
            self.create_timer(0.001, self.step)
            print("spinning", flush=True)

        def step(self):
            self.started += 1
            t = time.monotonic()
            while time.monotonic() - t < 0.02:
                pass
            self.finished += 1

        def destroy_node(self):
            print(f"started {self.started} finished {self.finished}", flush=True)
            super().destroy_node()

    sys.exit(run_node(Busy, executable="busy", description="busy loop"))
""")


@pytest.mark.parametrize("trial", range(3))
def test_sigint_while_a_callback_runs_ends_the_spin_after_it(trial: int, ros_domain: int,
                                                             tmp_path: Path) -> None:
    script = tmp_path / "busy.py"
    script.write_text(NODE, encoding="utf-8")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen([sys.executable, str(script)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 30.0
        line = ""
        while "spinning" not in line and time.monotonic() < deadline:
            line = proc.stdout.readline()
        assert "spinning" in line, "node did not start within 30 s"
        # the callback runs ~all the time: a signal lands inside it with probability ~1
        time.sleep(0.2 + random.Random(trial).uniform(0.0, 0.1))
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out
    counts = [ln for ln in out.splitlines() if ln.startswith("started")]
    assert len(counts) == 1, out
    _, started, _, finished = counts[0].split()
    assert int(started) >= 1 and started == finished, counts[0]
