"""Pole-landmark detection (spike and cluster) and EKF-SLAM from wheel encoders and a 2D laser, live and offline."""
