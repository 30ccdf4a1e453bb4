"""Which implementation runs the EKF's per-scan kernels: the C extension ``_ekf_c``
(``_ekf_c.c``, built by ``make build``) or the numpy code beside each caller; no rclpy.

The kernels are the loops over landmarks and (detection, landmark) pairs of
:func:`agv_slam.observation_model.predict_range_bearing`,
:func:`agv_slam.observation_model.valid_detections`,
:meth:`agv_slam.ekf.EkfSlam.innovation_covariances`,
:meth:`agv_slam.ekf.EkfSlam.predict` (the robot-landmark rows),
:func:`agv_slam.association.mahalanobis_table` and
:func:`agv_slam.association.predicted_visible`. Both give identical floats, except the
innovation covariances (summed in another order than numpy's BLAS call: the last bits),
which only feed the association's d² table; agv_slam/test/test_ekf_kernels.py compares
them. Design notes: ``docs/design.md`` (## Estimation).
"""

from __future__ import annotations

import importlib
import os
from types import ModuleType

#: "compiled" runs a C extension (built by make build), "pure" the numpy code.
IMPLEMENTATIONS = ("compiled", "pure")


def implementation_from_env(variable: str) -> str:
    """The implementation environment ``variable`` selects ("compiled" if unset); a value
    that is neither refuses the import."""
    chosen = os.environ.get(variable, "compiled")
    if chosen not in IMPLEMENTATIONS:
        raise ValueError(f"{variable}={chosen!r}: must be one of {', '.join(IMPLEMENTATIONS)}")
    return chosen


#: Environment variable that selects the EKF kernels' implementation at import.
IMPLEMENTATION_ENV = "AGV_EKF_IMPL"
IMPLEMENTATION = implementation_from_env(IMPLEMENTATION_ENV)

_LOADED: dict[str, ModuleType] = {}


def load_extension(name: str, env_variable: str) -> ModuleType:
    """The compiled extension ``agv_slam.<name>`` (built by make build from ``<name>.c``),
    imported once; ImportError naming ``env_variable`` (whose value "pure" runs the numpy
    code) if it is not built."""
    module = _LOADED.get(name)
    if module is None:
        try:
            module = importlib.import_module(f"agv_slam.{name}")
        except ImportError as exc:
            raise ImportError(f"agv_slam.{name} is not built (make build compiles it; "
                              f"{env_variable}=pure runs the numpy code)") from exc
        _LOADED[name] = module
    return module


def compiled() -> ModuleType | None:
    """``agv_slam._ekf_c`` if :data:`IMPLEMENTATION` is "compiled", else None (raises
    ImportError if it is selected but not built)."""
    if IMPLEMENTATION != "compiled":
        return None
    return load_extension("_ekf_c", IMPLEMENTATION_ENV)
