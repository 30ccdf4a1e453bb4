"""Simulated differential-drive AGV hardware (180 deg LMS, wheel encoders, drive) plus MCAP record and play nodes."""
