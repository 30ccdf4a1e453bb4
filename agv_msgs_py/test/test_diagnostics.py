"""The /diagnostics figures: rates over the window, latency, staleness, when to publish."""

from __future__ import annotations

import math

import pytest

from agv_msgs_py.config import ConfigError
from agv_msgs_py.conventions import DiagnosticLevel
from agv_msgs_py.diagnostics import (
    DiagnosticsConfig,
    DiagnosticsReporter,
    InputMonitor,
    hardware_id_for,
    status_name,
    summary_status,
)

CFG = DiagnosticsConfig(period_s=1.0, stale_timeout_s=1.0, window_s=5.0)


def test_rate_counts_the_window_and_falls_when_the_input_stops() -> None:
    m = InputMonitor("/scan", CFG, created_s=100.0)
    for k in range(250):  # 50 Hz for 5 s
        m.on_message(100.0 + 0.02 * (k + 1), latency_s=0.004 if k % 2 else 0.006)
    assert m.rate_hz(105.0) == pytest.approx(50.0)
    assert m.latency_s(105.0) == pytest.approx((0.005, 0.006))
    # 2 s after the last message the window (102.01, 107.01] holds 102.02 ... 105.00: 150
    assert m.rate_hz(107.01) == pytest.approx(150 / 5.0)
    # before the window is full, the rate is over the time since creation
    early = InputMonitor("/scan", CFG, created_s=0.0)
    for k in range(10):
        early.on_message(0.1 * (k + 1))
    assert early.rate_hz(1.0) == pytest.approx(10.0)


def test_a_required_input_is_error_once_older_than_the_timeout_an_optional_one_warns() -> None:
    req = InputMonitor("/joint_states", CFG, created_s=0.0)
    opt = InputMonitor("/cmd_vel", CFG, created_s=0.0, required=False)
    assert req.level(0.9) == DiagnosticLevel.OK  # never received, still within the timeout
    assert req.level(1.01) == DiagnosticLevel.ERROR
    assert "no message received in 1.0 s" in req.status("ekf_slam", 1.01).message
    req.on_message(2.0)
    assert req.level(3.0) == DiagnosticLevel.OK and req.level(3.01) == DiagnosticLevel.ERROR
    assert opt.level(1.5) == DiagnosticLevel.WARN


def test_stamps_on_another_time_base_are_a_clock_mismatch_error() -> None:
    """Wall-clock stamps read on sim time (or the reverse) give latencies of ~1.8e9 s: an
    ERROR naming the mismatch, not an OK input with an impossible latency."""
    for latency_s in (1.8e9, -1.8e9):
        m = InputMonitor("/scan", CFG, created_s=0.0)
        for k in range(25):
            m.on_message(0.04 * (k + 1), latency_s=latency_s)
        assert m.level(1.0) == DiagnosticLevel.ERROR
        assert "clock mismatch" in m.status("ekf_slam", 1.0).message
    ok = InputMonitor("/scan", CFG, created_s=0.0)
    ok.on_message(0.5, latency_s=0.9)  # late, not on another clock
    assert ok.level(1.0) == DiagnosticLevel.OK
    # once the mismatched messages left the window, the input is judged on the rest
    m.on_message(6.0, latency_s=0.01)
    assert m.level(6.5) == DiagnosticLevel.OK


def test_below_half_the_expected_rate_warns_once_the_window_is_full() -> None:
    m = InputMonitor("/scan", CFG, created_s=0.0, expected_rate_hz=25.0)
    for k in range(60):  # 10 Hz
        m.on_message(0.1 * (k + 1))
    assert m.level(6.0) == DiagnosticLevel.WARN
    assert "below half the expected 25 Hz" in m.status("d", 6.0).message
    assert InputMonitor("/s", CFG, 0.0, expected_rate_hz=25.0).level(0.5) == DiagnosticLevel.OK


def test_status_names_values_and_hardware_id() -> None:
    m = InputMonitor("/slam/odom", CFG, created_s=0.0)
    m.on_message(0.5)
    m.dropped, m.late = 2, 3
    st = m.status("backstepping_tracker", 0.6)
    assert st.name == "backstepping_tracker: slam/odom input" == status_name(
        "backstepping_tracker", "slam/odom input")
    assert st.values["dropped"] == "2" and st.values["late"] == "3"
    assert st.values["latency_mean_s"] == "nan" and st.values["received"] == "1"
    assert hardware_id_for("/") == "agv" and hardware_id_for("/agv1") == "agv1"
    assert hardware_id_for("/fleet/agv1") == "fleet_agv1" and hardware_id_for("/a", "x") == "x"
    s = summary_status("n: t", DiagnosticLevel.OK, "ok", {"f": 1.23456, "n": 3, "b": True})
    assert s.values == {"f": "1.235", "n": "3", "b": "True"}


def test_publishes_per_period_and_at_once_on_a_level_change() -> None:
    rep = DiagnosticsReporter(CFG)
    ok = [summary_status("n: a", DiagnosticLevel.OK, "ok", {})]
    err = [summary_status("n: a", DiagnosticLevel.ERROR, "dead", {})]
    assert rep.due(0.0, ok)
    assert not rep.due(0.25, ok) and not rep.due(0.75, ok)
    assert rep.due(1.0, ok)
    assert rep.due(1.25, err)  # the change: now, not at 2.0
    assert not rep.due(1.5, err) and rep.due(2.25, err)


def test_config_checks() -> None:
    with pytest.raises(ConfigError, match="stale_timeout_s"):
        DiagnosticsConfig(stale_timeout_s=10.0, window_s=5.0)
    assert CFG.check_period_s == 0.25
    assert DiagnosticsConfig(stale_timeout_s=0.4).check_period_s == pytest.approx(0.1)
    assert math.isclose(DiagnosticsConfig().period_s, 1.0)
