"""The one base class of every error agv_msgs_py raises."""

from __future__ import annotations


class AgvMsgsError(Exception):
    """Base of agv_msgs_py's errors (configuration, conversions, bags, ``ros2 run``).

    Each error also keeps the built-in class callers catch it as (``ValueError`` for an
    invalid value, ...), so ``except AgvMsgsError`` and ``except ValueError`` both work.
    """
