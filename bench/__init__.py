"""Benchmarks, the soak, and test support kept out of the packages (dense_ekf, evaluation)."""
