"""The sim node's import of the inverse of Eq. (1); the model is :mod:`agv_msgs_py.diff_drive`."""

from agv_msgs_py.diff_drive import twist_to_wheel_rates

__all__ = ["twist_to_wheel_rates"]
