"""Shared helpers of the benchmarks: machine description, timing statistics, result rows.

Every benchmark returns a list of :class:`Row` (one printed table line each) plus a
``details`` dict that goes into ``results.json``. Timings are wall-clock
(``time.perf_counter_ns``) medians and 99th percentiles over many repetitions within
one run, so that ratios between a core and its baseline are taken under the same load.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
OUT_DIR = REPO_ROOT / "out" / "bench"


@dataclass
class Row:
    """One line of the results table."""

    section: str  # "detector", "ekf", "rclpy", "offline", "live"
    item: str  # what was measured
    value: str  # the measurement, formatted with its unit
    target: str = ""  # the target, e.g. "<= 100 us"
    ok: bool | None = None  # None: no target
    note: str = ""

    @property
    def verdict(self) -> str:
        return "" if self.ok is None else ("PASS" if self.ok else "MISS")


@dataclass
class SectionResult:
    """What one benchmark produced."""

    name: str
    rows: list[Row] = field(default_factory=list)
    details: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    error: str = ""


def machine_info() -> dict[str, Any]:
    """CPU model, core count, Python and numpy versions, BLAS, load average."""
    model = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    blas = "unknown"
    try:
        cfg = np.show_config(mode="dicts")  # type: ignore[call-arg]
        deps = cfg.get("Build Dependencies", {}) if isinstance(cfg, dict) else {}
        b = deps.get("blas", {})
        blas = f"{b.get('name', '?')} {b.get('version', '')}".strip()
    except Exception:  # noqa: BLE001 - informational only
        blas = "unknown"
    try:
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    return {
        "cpu": model,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "blas": blas,
        "kernel": platform.release(),
        "loadavg_1_5_15": [round(v, 2) for v in load],
    }


def machine_line(info: dict[str, Any]) -> str:
    """One line describing the machine (printed with the table)."""
    la = info["loadavg_1_5_15"]
    return (f"machine: {info['cpu']}, {info['cores']} cores (shared with other work), "
            f"Python {info['python']}, numpy {info['numpy']} ({info['blas']}), "
            f"load avg {la[0]:.2f}/{la[1]:.2f}/{la[2]:.2f}")


def percentile_us(samples_ns: Sequence[int] | np.ndarray, q: float) -> float:
    """The q-th percentile of nanosecond samples, in microseconds."""
    return float(np.percentile(np.asarray(samples_ns, dtype=np.float64), q)) * 1e-3


def time_calls(fn: Callable[[], Any], repeats: int, warmup: int = 10) -> np.ndarray:
    """Wall time [ns] of ``repeats`` calls of ``fn`` (after ``warmup`` untimed calls)."""
    for _ in range(warmup):
        fn()
    out = np.empty(repeats, dtype=np.int64)
    clock = time.perf_counter_ns
    for i in range(repeats):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out


def time_batched(fn: Callable[[], Any], batch: int, rounds: int) -> np.ndarray:
    """Per-call wall time [ns] of very short calls: ``rounds`` batches of ``batch`` calls."""
    fn()
    out = np.empty(rounds, dtype=np.float64)
    clock = time.perf_counter_ns
    for i in range(rounds):
        t0 = clock()
        for _ in range(batch):
            fn()
        out[i] = (clock() - t0) / batch
    return out


def fmt_us(us: float) -> str:
    """Microseconds, with a sensible unit."""
    if us >= 1e6:
        return f"{us * 1e-6:.2f} s"
    if us >= 1e3:
        return f"{us * 1e-3:.2f} ms"
    return f"{us:.1f} us"


def fmt_bytes(n: float) -> str:
    for unit, scale in (("GB", 1 << 30), ("MB", 1 << 20), ("kB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{int(n)} B"


def format_table(rows: Sequence[Row]) -> str:
    """The results as a GitHub-markdown table."""
    head = ("section", "measurement", "value", "target", "", "note")
    body = [(r.section, r.item, r.value, r.target, r.verdict, r.note) for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h)
              for i, h in enumerate(head)]

    def line(cells: Sequence[str]) -> str:
        return "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True)) + " |"

    out = [line(head), "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    out += [line(b) for b in body]
    return "\n".join(out)


def write_results(path: Path, info: dict[str, Any], sections: Sequence[SectionResult],
                  args: dict[str, Any]) -> None:
    """Machine, arguments, every row and every section's details as JSON."""
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "machine": info,
        "args": args,
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "sections": [
            {"name": s.name, "wall_s": round(s.wall_s, 2), "error": s.error,
             "rows": [asdict(r) | {"verdict": r.verdict} for r in s.rows],
             "details": s.details}
            for s in sections
        ],
    }
    path.write_text(json.dumps(doc, indent=2, default=_json_default) + "\n", encoding="utf-8")


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")
