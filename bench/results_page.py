"""``docs/results/*.md``: a measured page, written by the command that measured it.

Each page starts with what wrote it (the command line), when and on what machine, so that a
figure quoted from it can be re-made; the body is the command's own table.
"""

from __future__ import annotations

import datetime
import os
import platform
import sys
from collections.abc import Sequence
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
RESULTS_DIR = REPO_ROOT / "docs" / "results"


def machine_line() -> str:
    """Cores, architecture, Python and the load average now."""
    load = os.getloadavg()
    return (f"{os.cpu_count()} cores, {platform.machine()}, Python {platform.python_version()}, "
            f"load {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}")


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command as a user types it from the repository root."""
    args = list(sys.argv if argv is None else argv)
    prog = args[0] if args else "?"
    try:
        rel = Path(prog).resolve().relative_to(REPO_ROOT)
        mod = ".".join(rel.with_suffix("").parts)
        head = f"python -m {mod}" if rel.parts[0] == "bench" else f"python {rel}"
    except ValueError:
        head = Path(prog).name
    return " ".join([head, *args[1:]])


def write_page(path: str | Path, title: str, make_target: str, body: str,
               argv: Sequence[str] | None = None) -> Path:
    """Write ``path``: a title, the provenance line, then ``body`` (Markdown)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    text = (f"# {title}\n\nWritten by `{make_target}` (`{command_line(argv)}`) on {now}, "
            f"{machine_line()}.\n\n{body.rstrip()}\n")
    p.write_text(text, encoding="utf-8")
    return p
