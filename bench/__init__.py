"""Benchmarks (``make bench``), the soak (``make soak``) and the dense EKF-SLAM oracle."""
