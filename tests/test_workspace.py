"""The workspace builds with colcon and every executable resolves as `ros2 run` does.

A fresh, non-symlink `colcon build --merge-install` into a temporary prefix, then each
executable is looked up through ament_index (package marker in
share/ament_index/resource_index/packages, file in lib/<pkg>/) and must answer
``--help`` with its parameter table, without touching DDS.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("agv_msgs_py", "agv_hw_sim", "agv_slam", "agv_control")
EXECUTABLES = {
    "agv_hw_sim": ("agv_sim", "record", "play"),
    "agv_slam": ("landmark_detector", "ekf_slam", "slam_offline", "mrclam_to_mcap"),
    "agv_control": ("backstepping_tracker",),
    "agv_msgs_py": ("ros2_run",),
}


@pytest.fixture(scope="module")
def colcon_prefix(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Build the four packages into a temporary install prefix (not symlinked)."""
    if shutil.which("colcon") is None:
        pytest.fail("colcon is not on PATH: the pinned requirements install colcon-common-extensions")
    base = tmp_path_factory.mktemp("colcon")
    cmd = ["colcon", "--log-base", str(base / "log"), "build", "--merge-install",
           "--base-paths", *[str(REPO / p) for p in PACKAGES],
           "--build-base", str(base / "build"), "--install-base", str(base / "install"),
           "--event-handlers", "console_cohesion-", "summary-"]
    res = subprocess.run(cmd, cwd=base, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, f"colcon build failed:\n{res.stdout}\n{res.stderr}"
    return base / "install"


def _prefix_env(prefix: Path) -> dict[str, str]:
    """Environment as `source <prefix>/setup.bash` gives it (computed by bash itself)."""
    out = subprocess.run(["bash", "-c", f"source {prefix}/setup.bash && env -0"],
                         capture_output=True, check=True, timeout=60,
                         env={k: v for k, v in os.environ.items()
                              if k not in ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "PYTHONPATH")})
    env = dict(item.split("=", 1) for item in out.stdout.decode().split("\0") if "=" in item)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def test_ament_index_markers_and_executables_layout(colcon_prefix: Path) -> None:
    markers = colcon_prefix / "share" / "ament_index" / "resource_index" / "packages"
    for pkg in PACKAGES:
        assert (markers / pkg).is_file(), f"missing ament index marker for {pkg}"
        assert (colcon_prefix / "share" / pkg / "package.xml").is_file()
    for pkg, exes in EXECUTABLES.items():
        for exe in exes:
            path = colcon_prefix / "lib" / pkg / exe
            assert path.is_file() and os.access(path, os.X_OK), f"{path} is not executable"


@pytest.mark.parametrize("package,executable",
                         [(p, e) for p, exes in EXECUTABLES.items() for e in exes if e != "ros2_run"])
def test_executable_resolves_via_ament_index_and_answers_help(colcon_prefix: Path, package: str,
                                                               executable: str) -> None:
    env = _prefix_env(colcon_prefix)
    code = ("import sys; from agv_msgs_py.ros_run import resolve_executable; "
            "print(resolve_executable(sys.argv[1], sys.argv[2]))")
    res = subprocess.run([sys.executable, "-c", code, package, executable], env=env,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    resolved = Path(res.stdout.strip())
    assert resolved == colcon_prefix / "lib" / package / executable
    helped = subprocess.run([str(resolved), "--help"], env=env, capture_output=True, text=True,
                            timeout=60)
    assert helped.returncode == 0, helped.stderr
    assert "usage" in helped.stdout.lower()


def test_ros2_run_helper_reports_unknown_executable(colcon_prefix: Path) -> None:
    env = _prefix_env(colcon_prefix)
    res = subprocess.run([sys.executable, "-m", "agv_msgs_py.ros_run", "agv_hw_sim", "nope"],
                         env=env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 1
    assert "no executable 'nope' in package 'agv_hw_sim'" in res.stderr
    assert "agv_sim" in res.stderr


SCRIPTS = ("bringup/demo.py", "bringup/report.py", "bringup/param_reference.py",
           "bench/eval_real.py", "bench/soak.py", "bench/run_all.py", "bench/mrclam_stats.py",
           "bench/detector_clutter.py", "bench/sweep.py", "bench/replay.py",
           "bench/loop_vs_dds.py", "bench/knob_check.py", "bench/ray_check.py")


@pytest.mark.parametrize("script", SCRIPTS)
def test_repo_scripts_answer_help(script: str) -> None:
    """Every command-line script of the repo prints its usage (argparse %-formats help
    strings: a literal '%', as in the hard profile's description, must be doubled)."""
    res = subprocess.run([sys.executable, str(REPO / script), "--help"], cwd=REPO,
                         capture_output=True, text=True, timeout=60,
                         env={**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.startswith("usage:")
