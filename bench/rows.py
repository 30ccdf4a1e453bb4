"""Results files of one row per run (JSON lines), appended as runs finish.

An interrupted writer loses nothing already written: every row is flushed and fsync'ed, and
a reader skips a last line that was cut short.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a results file; a line cut short by an interruption is skipped."""
    rows: list[dict[str, Any]] = []
    if not path.exists():
        return rows
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and "key" in row:
            rows.append(row)
    return rows


def json_safe(obj: Any) -> Any:
    """NaN/inf → None (strict JSON), numpy scalars → Python, recursively."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(float(obj)) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def append_row(path: Path, row: Mapping[str, Any]) -> None:
    """Append one row (one JSON line) and flush it to disk."""
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(json.dumps(json_safe(dict(row)), sort_keys=True) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


