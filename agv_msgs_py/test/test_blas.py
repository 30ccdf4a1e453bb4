"""limit_blas_threads: the nodes' and slam_offline's BLAS runs on one thread unless the user
set a thread count (agv_msgs_py/blas.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from agv_msgs_py.blas import BLAS_THREAD_VARIABLES

PKG = Path(__file__).resolve().parents[1]
PROBE = ("import json, numpy, threadpoolctl\n"
         "from agv_msgs_py.blas import limit_blas_threads\n"
         "limited = limit_blas_threads()\n"
         "blas = [i['num_threads'] for i in threadpoolctl.threadpool_info()"
         " if i['user_api'] == 'blas']\n"
         "print(json.dumps({'limited': limited, 'threads': blas}))\n")


def _probe(**env: str) -> dict:
    clean = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARIABLES}
    out = subprocess.run([sys.executable, "-c", PROBE], env={**clean, **env,
                         "PYTHONPATH": f"{PKG}{os.pathsep}{clean.get('PYTHONPATH', '')}"},
                         capture_output=True, text=True, timeout=60, check=True)
    return json.loads(out.stdout)


def test_numpy_blas_is_limited_to_one_thread() -> None:
    res = _probe()
    assert res["limited"] is True
    assert res["threads"] and all(n == 1 for n in res["threads"])


@pytest.mark.parametrize("variable", BLAS_THREAD_VARIABLES)
def test_a_thread_count_the_user_set_is_left_alone(variable: str) -> None:
    res = _probe(**{variable: "2"})
    assert res["limited"] is False
    if variable != "MKL_NUM_THREADS":  # numpy's OpenBLAS reads the other two
        assert res["threads"] == [2]
