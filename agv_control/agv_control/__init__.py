"""Backstepping trajectory tracking controller for a differential-drive AGV."""
