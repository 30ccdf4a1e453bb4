"""Every error class of a package derives from that package's one base class."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

from agv_control.errors import AgvControlError
from agv_hw_sim.errors import AgvHwSimError
from agv_msgs_py.errors import AgvMsgsError
from agv_slam.errors import AgvSlamError

BASES: dict[str, type[Exception]] = {
    "agv_msgs_py": AgvMsgsError,
    "agv_hw_sim": AgvHwSimError,
    "agv_slam": AgvSlamError,
    "agv_control": AgvControlError,
}

#: Errors in modules that are being rewritten elsewhere; each must move under its package's
#: base there. The test fails when one already derives from it (drop it from this set then).
NOT_YET_DERIVED: set[str] = set()


def package_errors(package: str) -> dict[str, type[BaseException]]:
    """``module.Class`` → class, for every exception (not warning) defined in ``package``."""
    pkg = importlib.import_module(package)
    found: dict[str, type[BaseException]] = {}
    for info in pkgutil.walk_packages(pkg.__path__, prefix=package + "."):
        module = importlib.import_module(info.name)
        for name, obj in vars(module).items():
            if (inspect.isclass(obj) and issubclass(obj, BaseException)
                    and not issubclass(obj, Warning) and obj.__module__ == info.name):
                found[f"{info.name}.{name}"] = obj
    return found


@pytest.mark.parametrize("package", sorted(BASES))
def test_every_error_derives_from_the_package_base(package: str) -> None:
    base = BASES[package]
    errors = package_errors(package)
    assert f"{package}.errors.{base.__name__}" in errors
    stray = sorted(n for n, cls in errors.items()
                   if not issubclass(cls, base) and n not in NOT_YET_DERIVED)
    assert stray == [], f"errors of {package} not derived from {base.__name__}: {stray}"
    done = sorted(n for n, cls in errors.items() if n in NOT_YET_DERIVED and issubclass(cls, base))
    assert done == [], f"derive from {base.__name__} now, drop from NOT_YET_DERIVED: {done}"
    missing = sorted(n for n in NOT_YET_DERIVED if n.startswith(package + ".") and n not in errors)
    assert missing == [], f"gone, drop from NOT_YET_DERIVED: {missing}"


def test_errors_keep_the_builtin_class_callers_catch() -> None:
    from agv_control.backstepping import ControlError
    from agv_control.limits import LimitError
    from agv_control.paths import TrajectoryError
    from agv_hw_sim.world import WorldError
    from agv_msgs_py.config import ConfigError
    from agv_msgs_py.conversions import ConversionError
    from agv_msgs_py.diff_drive import DiffDriveError
    from agv_msgs_py.ros_run import ExecutableNotFound
    from agv_slam.detector_base import ScanError
    from agv_slam.ekf import SlamError

    for cls in (ControlError, LimitError, TrajectoryError, DiffDriveError, WorldError,
                ConfigError, ConversionError, ScanError):
        assert issubclass(cls, ValueError), cls
    assert issubclass(ExecutableNotFound, LookupError)
    # A trajectory error is a parameter error of the tracker: caught as ConfigError too.
    err = TrajectoryError("laps", "must be >= 1")
    assert isinstance(err, AgvControlError) and isinstance(err, ConfigError)
    assert (str(err), err.parameter, err.reason) == ("parameter 'laps': must be >= 1", "laps",
                                                     "must be >= 1")
    scan = ScanError("increment", "bad angle_increment")
    assert (str(scan), scan.cause) == ("bad angle_increment", "increment")
    slam = SlamError("map full", max_landmarks=3)
    assert (str(slam), slam.context) == ("map full (max_landmarks=3)", {"max_landmarks": 3})
