"""Every test process (each pytest-xdist worker) runs BLAS on one thread, as the nodes do
(agv_msgs_py/blas.py): the workers share the two cores of the development machine, and a
second BLAS thread per worker only waits for a core (agv_slam/test: 151 s with the default
threads, 119 s with one, one run each beside other work)."""

from agv_msgs_py.blas import limit_blas_threads

limit_blas_threads()
