"""The one base class of every error agv_slam raises."""

from __future__ import annotations


class AgvSlamError(Exception):
    """Base of agv_slam's errors (scans, EKF-SLAM, the SLAM pipeline).

    Each error also keeps the built-in class callers catch it as (``ValueError`` for an
    invalid value, ...), so ``except AgvSlamError`` and ``except ValueError`` both work.
    """
