"""The one base class of every error agv_hw_sim raises."""

from __future__ import annotations


class AgvHwSimError(Exception):
    """Base of agv_hw_sim's errors (world files, kinematics, the simulator).

    Each error also keeps the built-in class callers catch it as (``ValueError`` for an
    invalid value, ...), so ``except AgvHwSimError`` and ``except ValueError`` both work.
    """
