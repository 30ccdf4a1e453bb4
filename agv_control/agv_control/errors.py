"""The one base class of every error agv_control raises."""

from __future__ import annotations


class AgvControlError(Exception):
    """Base of agv_control's errors (trajectories, limits, the control law).

    Each error also keeps the built-in class callers catch it as (``ValueError`` for an
    invalid value, ...), so ``except AgvControlError`` and ``except ValueError`` both work.
    """
