"""Test support shared by the tests and the benchmarks: ground-truth laps with SLAM metrics
(``evaluation``) and the dense EKF-SLAM oracle (``dense_ekf``)."""
