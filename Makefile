# Two commands are the contract: `make demo` (the main job) and `make test` (every test).
# Each does its own set-up: a venv with the pinned requirements, then a colcon build of
# the four ament_python packages into install/ (executables in install/lib/<pkg>/, ament
# index markers in install/share/ament_index/, exactly where `ros2 run` looks).
SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
PKGS   := agv_msgs_py agv_hw_sim agv_slam agv_control
SOURCES := $(shell find $(PKGS) -name '*.py' -o -name '*.c' -o -name 'setup.cfg' -o -name 'package.xml' -o -name '*.yaml' | grep -v __pycache__)
# tf2_msgs (TFMessage on /tf, /tf_static): a ROS install's when importable from outside this
# workspace; else generated from third_party/tf2_msgs with the rosidl wheels (~30 s, once).
TF2_MSGS := $(shell $(PY) -c "import os, sys, tf2_msgs; \
  sys.exit(os.path.abspath(tf2_msgs.__file__).startswith('$(CURDIR)/install/'))" >/dev/null 2>&1 \
  || echo third_party/tf2_msgs)
SOURCES += $(if $(TF2_MSGS),$(shell find $(TF2_MSGS) -type f))
# The stack's own interface types (agv_interfaces/action/FollowPath), generated with rosidl.
IFACES := agv_interfaces
SOURCES += $(shell find $(IFACES) cmake -type f)

# DDS stays on this machine. ROS_DOMAIN_ID is reserved per run by the demo and the
# tests (domain_coordinator); set it yourself to pick one.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export PYTHONUNBUFFERED := 1
# Ray (make sweep, replay-all, eval-real) sends no usage statistics.
export RAY_USAGE_STATS_ENABLED := 0
# Everything runs inside the venv and the colcon install space.
ENV := set +u && source $(VENV)/bin/activate && source install/setup.bash && set -u &&

.PHONY: all venv build test test-fast demo demo-results report bench eval-real soak soak-overload sample-bag params-doc lint clean sweep replay-all detection-profile
all: build

$(VENV)/.stamp: requirements.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip==26.3
	$(PY) -m pip install --quiet -r requirements.txt
	touch $@
venv: $(VENV)/.stamp

install/.stamp: $(VENV)/.stamp $(SOURCES)
	source $(VENV)/bin/activate && \
	  export AMENT_PREFIX_PATH="$(abspath $(VENV))$${AMENT_PREFIX_PATH:+:$$AMENT_PREFIX_PATH}" && \
	  export CMAKE_PREFIX_PATH="$(abspath $(VENV))$${CMAKE_PREFIX_PATH:+:$$CMAKE_PREFIX_PATH}" && \
	  colcon --log-base log build --merge-install --symlink-install \
	  --base-paths $(PKGS) $(IFACES) $(TF2_MSGS) --build-base build --install-base install \
	  --event-handlers console_cohesion- summary-
	@# Byte-code compiled once here: with PYTHONDONTWRITEBYTECODE set (as on CI machines)
	@# every node start would compile these modules anew (0.3 s of CPU per ekf_slam start).
	$(PY) -m compileall -q -j 0 $(foreach p,$(PKGS),$(p)/$(p)) bringup bench tests/support >/dev/null
	touch $@
build: install/.stamp

# Every test runs once: a flaky test is a bug to fix, not to retry (PYTEST_RERUNS=N retries
# failures N times, for diagnosis only). The 25 slowest tests are listed in every run.
# PYTHONDONTWRITEBYTECODE is cleared for pytest: it keeps the assertion-rewritten test modules
# in __pycache__, which each worker otherwise rewrites at every run (7 s of CPU per worker).
# PYTEST_WORKERS pytest-xdist workers (0: one process): the tests that run a whole stack in
# real time go one after the other to one worker, first; every other module beside them on
# the others (tests/conftest.py). 3 on the 2-core reference machine: the tests wait on DDS and
# sim time more than they compute (docs/testing.md has the timings).
PYTEST_RERUNS ?= 0
PYTEST_WORKERS ?= 3
test: build
	$(ENV) PYTHONDONTWRITEBYTECODE= python -m pytest -rfER --durations=25 -n $(PYTEST_WORKERS) --dist loadgroup --no-loadscope-reorder \
	  --reruns $(PYTEST_RERUNS) --reruns-delay 2 $(PYTEST_ARGS) || { rc=$$?; \
	  if [ $$rc -eq 5 ]; then echo "pytest collected no tests: failing"; fi; exit $$rc; }

test-fast: build
	$(ENV) python -m pytest -m "not integration and not slow" $(PYTEST_ARGS)

demo: build
	$(ENV) python bringup/demo.py $(DEMO_ARGS)

demo-results: build
	$(ENV) python bringup/demo.py --results docs/results $(DEMO_ARGS)

bench: build
	$(ENV) python bench/run_all.py --report docs/results/bench.md $(BENCH_ARGS)

# The landmark evidence model's detection profile (Pd, Pf per range bin) measured on the
# simulator's default and hard halls and on MRCLAM Dataset 1 -> docs/results/detection_profile.md.
detection-profile: build
	$(ENV) python -m bench.detection_profile --report docs/results/detection_profile.md $(PROFILE_ARGS)

# slam_offline on the five robots of UTIAS MRCLAM Dataset 1 (data/mrclam/, barcodes dropped):
# ATE, map size, landmark RMSE, x real time per robot -> out/eval-real/results.json.
eval-real: build
	$(ENV) python bench/eval_real.py --report docs/results/eval_real.md --windows 0,250,500 $(EVAL_ARGS)

# Monte Carlo: scenarios x seeds of the in-process closed loop (and open-loop replays) as Ray
# tasks on a local cluster (127.0.0.1, no dashboard, no usage statistics) or RAY_ADDRESS ->
# out/sweep/ (rows.jsonl, summary.md, figures) and docs/results/sweep.md.
SWEEP_ARGS ?= --scenarios default,hard,hard_geometry,large:10 --seeds 50 --bags bags/demo_loop.mcap
sweep: build
	$(ENV) python -m bench.sweep $(SWEEP_ARGS) --report docs/results/sweep.md

# slam_offline over every bag under DIR as Ray tasks, scored against /ground_truth.
DIR ?= bags
replay-all: build
	$(ENV) python -m bench.replay $(DIR) $(REPLAY_ARGS)

# The 10-minute soak of the whole stack at the highest rate this machine sustains (2.5x):
# it must track. soak-overload: 5x, over capacity: it must stay on its path or stop.
soak: build
	$(ENV) python bench/soak.py --report docs/results/soak.md $(SOAK_ARGS)

soak-overload: build
	$(ENV) python bench/soak.py --rate 5 --expect safe --out out/soak-overload --report docs/results/soak_overload.md $(SOAK_ARGS)

# Figure + metrics from any bag: make report BAG=out/demo/demo.mcap OUT=out/report
BAG ?= out/demo/demo.mcap
OUT ?= out/report
report: build
	$(ENV) python bringup/report.py $(BAG) --out $(OUT)

# Re-make bags/demo_loop.mcap (the sample recording) with the command documented in bags/.
sample-bag: build
	bash bags/make_sample.sh

params-doc: build
	$(ENV) python bringup/param_reference.py --write

# Pure cores (no rclpy): type-checked strictly enough to matter.
CORE_MODULES := agv_msgs_py/agv_msgs_py/{errors,blas,geometry,diff_drive,config,robot,robot_description,conventions,msg_definitions,type_hash,bag_metadata,tf,param_overrides,diagnostics,urdf}.py \
  agv_hw_sim/agv_hw_sim/{errors,world,lidar,encoders,drive,sim_core,play_core,record_core,live_view_core}.py \
  agv_slam/agv_slam/{errors,chi2,consistency,detector,detector_base,rod_fit,scan_landmarks,kernels,motion_model,observation_model,gaussian_update,estimator,estimator_kind,step_listener,ekf_state,ekf,cekf,association,landmark_evidence,landmark_lifecycle,map_maintenance,slam_config,slam_pipeline,pipeline_io,detection_cadence,map_file,localization,relocalization,smoother,smoother_association,smoother_factors,smoother_revision}.py \
  agv_control/agv_control/{errors,paths,trajectories,waypoints,backstepping,limits,tracker_core,follow_path}.py \
  bringup/closed_loop.py bench/{fanout,sweep,replay}.py

lint: venv
	$(VENV)/bin/ruff check $(PKGS) tests bringup bench
	MYPYPATH=agv_msgs_py:agv_hw_sim:agv_slam:agv_control $(VENV)/bin/mypy \
	  --ignore-missing-imports --follow-imports=silent $(CORE_MODULES)

clean:
	rm -rf build install log out .pytest_cache
