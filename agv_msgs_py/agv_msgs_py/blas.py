"""The BLAS thread count of the stack's processes; no rclpy.

Every node spins one single-threaded executor and its matrices are small (the EKF state of
a few hundred landmarks at most per update), so BLAS threads buy nothing and, on a machine
whose cores the other nodes share, cost a great deal: at n = 100 landmarks an EKF scan took
0.52 ms of CPU with one OpenBLAS thread and 6.1 ms with two beside two busy processes on the
2-core development machine (bench/bench_ekf.py's scenario; below ~50 landmarks OpenBLAS does
not thread and both are equal). Design notes: ``docs/design.md`` (## Timing).
"""

from __future__ import annotations

import os

#: The variables by which a user sets the BLAS thread count; any of them set is left alone.
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def limit_blas_threads(threads: int = 1) -> bool:
    """Limit the BLAS libraries loaded in this process (numpy's OpenBLAS) to ``threads``,
    unless the user set one of :data:`BLAS_THREAD_VARIABLES`; True if it limited them."""
    if any(os.environ.get(v) for v in BLAS_THREAD_VARIABLES):
        return False
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=threads, user_api="blas")
    return True
