"""The launch-less bringup of the stack: supervisor, demo, report, metrics, parameter reference."""
