"""Conventions (topics, frames, QoS), message<->numpy conversions, parameter handling and MCAP I/O for the AGV stack. No nodes."""
