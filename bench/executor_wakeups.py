"""What a node on sim time pays for /clock, per rclpy executor.

A publisher process sends /clock at 100 Hz (agv_sim's rate: one per 10 ms wall tick); a
node process with ``use_sim_time`` and a 50 Hz sim-time timer (the tracker's watchdog rate)
spins for ``--seconds`` with each executor of ``agv_msgs_py.node_runtime.make_executor`` and
prints its CPU share and how many timer calls it got. Loopback DDS on a reserved domain.

    python -m bench.executor_wakeups [--seconds 10]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import time

from agv_hw_sim.sim_node import MIN_TICK_S as CLOCK_PERIOD_S  # [s] agv_sim's /clock period

TIMER_PERIOD_S = 0.02  # [s] the sim-time timer of the measured node


def publish_clock(seconds: float) -> None:
    """Publish /clock every CLOCK_PERIOD_S of wall time, starting at 0, for ``seconds``."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock

    from agv_msgs_py import qos
    from agv_msgs_py.conversions import ns_to_stamp

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)  # SIGINT ends the loop
    node = rclpy.create_node("bench_clock")
    pub = node.create_publisher(Clock, "/clock", qos.qos_for_topic("/clock"))
    period_ns = int(CLOCK_PERIOD_S * 1e9)
    t0, i = time.monotonic(), 0
    with contextlib.suppress(KeyboardInterrupt, ExternalShutdownException):
        while rclpy.ok() and time.monotonic() - t0 < seconds:
            i += 1
            pub.publish(Clock(clock=ns_to_stamp(i * period_ns)))
            time.sleep(max(0.0, t0 + i * CLOCK_PERIOD_S - time.monotonic()))


def measure_node(kind: str, seconds: float) -> None:
    """Spin a sim-time node with executor ``kind``; print 'kind cpu_pct calls expected'."""
    import rclpy
    from rclpy.parameter import Parameter

    from agv_msgs_py.node_runtime import make_executor

    rclpy.init()
    node = rclpy.create_node("bench_sim_time", parameter_overrides=[
        Parameter("use_sim_time", value=True)])
    calls = [0]
    node.create_timer(TIMER_PERIOD_S, lambda: calls.__setitem__(0, calls[0] + 1))
    executor = make_executor(kind)
    executor.add_node(node)
    deadline = time.monotonic() + 30.0
    while node.get_clock().now().nanoseconds == 0:  # the first /clock
        if time.monotonic() > deadline:
            raise SystemExit("no /clock within 30 s")
        executor.spin_once(timeout_sec=0.1)
    sim0 = node.get_clock().now().nanoseconds
    calls[0] = 0
    t0, c0 = time.monotonic(), time.process_time()
    while time.monotonic() - t0 < seconds:
        executor.spin_once(timeout_sec=0.1)
    cpu_pct = 100.0 * (time.process_time() - c0) / (time.monotonic() - t0)
    sim_s = (node.get_clock().now().nanoseconds - sim0) * 1e-9
    print(f"{kind} {cpu_pct:.2f} {calls[0]} {sim_s / TIMER_PERIOD_S:.0f}", flush=True)
    node.destroy_node()
    rclpy.shutdown()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="wall seconds per executor")
    ap.add_argument("--role", choices=("clock", "node"), help=argparse.SUPPRESS)
    ap.add_argument("--executor", default="events", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role == "clock":
        publish_clock(args.seconds)
        return 0
    if args.role == "node":
        measure_node(args.executor, args.seconds)
        return 0
    from bringup.supervisor import reserved_domain

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    me = [sys.executable, "-m", "bench.executor_wakeups", "--seconds"]
    print(f"/clock at {1 / CLOCK_PERIOD_S:.0f} Hz, sim-time timer at {1 / TIMER_PERIOD_S:.0f} "
          f"Hz, {args.seconds:g} s per executor")
    print(f"{'executor':<10}{'CPU of a core':>15}{'timer calls':>14}{'expected':>10}")
    with reserved_domain():
        for kind in ("single", "events"):
            clock = subprocess.Popen([*me, str(args.seconds + 8.0), "--role", "clock"])
            try:
                out = subprocess.run([*me, str(args.seconds), "--role", "node",
                                      "--executor", kind], capture_output=True, text=True,
                                     timeout=args.seconds + 60.0, check=True).stdout.split()
            finally:
                clock.send_signal(signal.SIGINT)
                clock.wait(timeout=10.0)
            print(f"{out[0]:<10}{float(out[1]):>14.1f}%{out[2]:>14}{out[3]:>10}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
