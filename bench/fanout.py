"""Fan independent runs out over cores with Ray, or run them serially: one interface.

    for job, outcome in fan_out(run_one, jobs, address=None, workers=2):
        ...  # outcome: the function's return value, or a Failure

A local cluster is started in-process by default (``ray.init`` with the node on
127.0.0.1, no dashboard, usage statistics off: nothing leaves loopback); ``address``
(or ``RAY_ADDRESS``) joins a running cluster instead, e.g. one started with
``ray start --head --node-ip-address=127.0.0.1``. A worker process that dies mid-task is
retried by Ray (``max_retries``); a task that still fails, or raises, comes back as a
:class:`Failure` naming the job, so one bad run never stops the others. Results come in
the order the runs finish; ``serial=True`` runs the same function in this process, in
order (the reference a Ray run must reproduce).

Design notes: ``docs/design.md`` (bench/sweep.py).
"""

from __future__ import annotations

import logging
import os
import sys
import traceback
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

REPO_ROOT = Path(__file__).resolve().parents[1]
J = TypeVar("J")
R = TypeVar("R")

#: Environment of every Ray process started here: loopback only, no usage statistics.
RAY_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_DISABLE_DOCKER_CPU_WARNING": "1",
           "RAY_ACCEL_ENV_VAR_OVERRIDE_ON_ZERO": "0"}
#: Ray's switch for clusters beyond one host; "0" keeps a local cluster on 127.0.0.1.
LOCAL_ONLY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
#: What a single run may use: one core (numpy's BLAS threads too), as the nodes.
ONE_CORE_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass(frozen=True)
class Failure:
    """A run that did not return: ``kind`` ``error`` (it raised) or ``worker_died`` (its
    process was killed and Ray's retries ran out); ``text`` the reason."""

    kind: str
    text: str


def _python_path() -> str:
    """PYTHONPATH for the workers: the repository root and the four packages' folders
    (as pytest.ini), then what this process already has."""
    parts = [str(REPO_ROOT), *(str(REPO_ROOT / p) for p in
                               ("agv_msgs_py", "agv_hw_sim", "agv_slam", "agv_control"))]
    old = os.environ.get("PYTHONPATH", "")
    return os.pathsep.join(parts + ([old] if old else []))


def init_ray(address: str | None = None, workers: int | None = None) -> Any:
    """``ray.init``: a local cluster on 127.0.0.1 with ``workers`` CPUs (default: all), or
    join ``address`` / ``$RAY_ADDRESS``. Returns the ray module."""
    for k, v in {**RAY_ENV, **ONE_CORE_ENV}.items():
        os.environ.setdefault(k, v)
    os.environ["PYTHONPATH"] = _python_path()
    address = address or os.environ.get("RAY_ADDRESS") or None
    if not address:
        # A local cluster on loopback only. Ray resolves a node address of 127.0.0.1 to the
        # machine's outward address (to be reachable from other nodes) unless its single-host
        # mode is on (read when ray is imported); with it every server of the cluster (GCS,
        # raylet, workers, agents) binds 127.0.0.1 (tests/test_sweep.py checks the sockets).
        os.environ[LOCAL_ONLY_ENV] = "0"
    import ray

    if ray.is_initialized():
        return ray
    if address:
        ray.init(address=address, include_dashboard=False, log_to_driver=False,
                 logging_level=logging.WARNING)
    else:
        ray.init(num_cpus=workers, _node_ip_address="127.0.0.1", include_dashboard=False,
                 log_to_driver=False, logging_level=logging.WARNING)
        node_ip = ray._private.worker.global_worker.node.node_ip_address
        if node_ip != "127.0.0.1":  # ray was imported before the switch was set
            ray.shutdown()
            raise RuntimeError(f"the local Ray cluster came up on {node_ip}, not 127.0.0.1: "
                               f"set {LOCAL_ONLY_ENV}=0 before ray is imported")
    return ray


def _call(fn: Callable[[J], R], job: J) -> R | Failure:
    try:
        return fn(job)
    except Exception as exc:  # a failed run is a row, not the end of the sweep
        last = traceback.extract_tb(exc.__traceback__)[-1:]
        where = f" ({last[0].filename}:{last[0].lineno})" if last else ""
        return Failure("error", f"{type(exc).__name__}: {exc}{where}")


def fan_out(fn: Callable[[J], R], jobs: Iterable[J], *, serial: bool = False,
            address: str | None = None, workers: int | None = None,
            max_retries: int = 2) -> Iterator[tuple[J, R | Failure]]:
    """``fn(job)`` for every job, as Ray tasks (or serially), yielding ``(job, outcome)``
    as each finishes. ``fn`` must be a module-level function (Ray pickles it by name)."""
    jobs = list(jobs)
    if serial:
        for job in jobs:
            yield job, _call(fn, job)
        return
    ray = init_ray(address, workers)
    task = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(_call)
    fn_ref = ray.put(fn)
    pending = {task.remote(fn_ref, job): job for job in jobs}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        ref = done[0]
        job = pending.pop(ref)
        try:
            outcome = ray.get(ref)
        except ray.exceptions.WorkerCrashedError as exc:
            outcome = Failure("worker_died", f"worker process died {max_retries + 1} times: "
                              f"{str(exc).splitlines()[0]}")
        except ray.exceptions.RayError as exc:
            outcome = Failure("worker_died", f"{type(exc).__name__}: "
                              f"{str(exc).splitlines()[0]}")
        yield job, outcome


def shutdown() -> None:
    """Stop the local cluster this process started (nothing if none)."""
    if "ray" in sys.modules:
        import ray

        if ray.is_initialized():
            ray.shutdown()
