"""The topics ``docs/foxglove_layout.json`` shows: what a live view or a bag must carry for
the layout to draw everything."""

from __future__ import annotations

import json
from pathlib import Path

LAYOUT = Path(__file__).resolve().parents[2] / "docs" / "foxglove_layout.json"


def layout_topics(path: Path = LAYOUT) -> set[str]:
    """Visible 3D topics, topic-sourced 3D layers (the URDF), plotted and raw-message topics."""
    panels = json.loads(path.read_text(encoding="utf-8"))["configById"]
    topics: set[str] = set()
    for pid, cfg in panels.items():
        if pid.startswith("3D!"):
            topics |= {t for t, c in cfg.get("topics", {}).items() if c.get("visible")}
            topics |= {lay["topic"] for lay in cfg.get("layers", {}).values()
                       if lay.get("sourceType") == "topic"}
        elif pid.startswith("Plot!"):
            topics |= {p["value"].split(".", 1)[0] for p in cfg.get("paths", [])}
        elif pid.startswith("RawMessages!"):
            topics.add(cfg["topicPath"].split(".", 1)[0])
    return topics
