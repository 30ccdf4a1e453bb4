"""The one base class of every error agv_slam raises."""

from __future__ import annotations

from typing import Any


class AgvSlamError(Exception):
    """Base of agv_slam's errors (scans, EKF-SLAM, the SLAM pipeline).

    Each error also keeps the built-in class callers catch it as (``ValueError`` for an
    invalid value, ...), so ``except AgvSlamError`` and ``except ValueError`` both work.
    """


class SlamError(AgvSlamError):
    """An EKF-SLAM operation failed; ``context`` holds the values involved."""

    def __init__(self, message: str, **context: Any) -> None:
        detail = ", ".join(f"{k}={v!r}" for k, v in context.items())
        super().__init__(f"{message} ({detail})" if detail else message)
        self.context = context
