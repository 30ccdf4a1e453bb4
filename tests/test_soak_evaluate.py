"""bench/soak.py's verdict on hand-made window series (no stack): the latency-drift rule.

Design notes: ``docs/design.md`` (tests/test_soak_short.py, the drift rule).
"""

from __future__ import annotations

from typing import Any

from bench import soak


def _window(k: int, p50: float, p95: float) -> dict[str, Any]:
    lat = {"n": 500, "p50": p50, "p95": p95, "max": 2.0 * p95}
    return {"wall_s": 10.0 * (k + 1), "nodes": {"ekf_slam": {"rss_mb": 95.0}},
            "detector_latency_ms": dict(lat), "ekf_latency_ms": dict(lat),
            "map": {"n": 16, "duplicates": 0, "spurious": 0},
            "slam_error_m": {"rms": 0.003, "max": 0.006}, "tracking_error_max_m": 0.003,
            "true_error_moving_max_m": 0.006, "achieved_rate": 1.0, "sim_time_s": 10.0 * k}


def _report(series: list[tuple[float, float]]) -> dict[str, Any]:
    return {"windows": [_window(k, a, b) for k, (a, b) in enumerate(series)],
            "nodes": ["ekf_slam"], "warnings": {"ekf_slam": {}}, "expect": "track",
            "worst_map": {"n": 16, "duplicates": 0, "spurious": 0},
            "duplicate_map_messages": 0, "rods": [[0.0, 0.0]] * 16, "rods_passed": 16}


def test_the_p95_of_an_idle_ci_run_that_rose_without_its_median_is_not_a_drift() -> None:
    """ekf_slam windows of a 90 s soak at 1x on an idle 2-core machine (p50, p95 in ms):
    p95 thirds 16.5 -> 35.3 (> 2x + 2), p50 thirds 5.6 -> 8.7 (< 2x + 2)."""
    run = [(5.628, 16.452), (5.602, 12.799), (6.219, 20.01), (7.962, 25.046),
           (6.888, 24.175), (7.822, 33.133), (8.688, 35.252), (7.812, 23.125),
           (8.698, 51.877)]
    rep = _report(run)
    assert soak.evaluate(rep) == []
    lat = rep["summary"]["latency"]["ekf_latency_ms"]
    assert (lat["first_third_p50"], lat["last_third_p50"]) == (5.628, 8.688)
    assert (lat["first_third_p95"], lat["last_third_p95"]) == (16.452, 35.252)
    assert lat["drift_judged"] is True


def test_a_median_that_grows_is_a_drift_and_two_windows_are_not_judged() -> None:
    """A backlog: the median rises 3 -> 9.5 ms (> 2 x 3 + 2); the same series in two
    windows (one per third) is reported, not judged."""
    grow = [(3.0, 9.0), (3.2, 9.5), (2.9, 9.1), (5.0, 12.0), (6.0, 14.0), (7.0, 16.0),
            (9.0, 20.0), (9.5, 21.0), (10.0, 22.0)]
    rep = _report(grow)
    fails = soak.evaluate(rep)
    assert len(fails) == 2 and all("median latency drifted 3.0 -> 9.5 ms" in f for f in fails)
    two = _report([grow[0], grow[-1]])
    assert soak.evaluate(two) == []
    assert two["summary"]["latency"]["ekf_latency_ms"]["drift_judged"] is False
