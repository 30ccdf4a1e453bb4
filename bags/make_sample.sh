#!/usr/bin/env bash
# Makes bags/demo_loop.mcap, the sample recording of `make demo` (issue 5): the default loop
# (rounded rectangle, 70 s) in the default world, SLAM in the loop, at 1.0x real
# time, through the `make`-built install and bringup/demo.py (the supervisor), DDS on
# loopback. Run it as `make sample-bag` (which builds first) or directly after `make build`.
#
# Differences to bringup/stack.yaml, all in a derived params file:
#   * record excludes /slam/path (it repeats /slam/odom: up to 2000 poses twice a second),
#     /cmd_vel (in no metric; /reference_pose and /tracking_error carry the same ticks) and
#     /landmarks/shape (the detector's diameters; slam_offline re-detects from /scan), and
#     writes larger chunks (4 MiB, every 30 s), so the sample stays under 6 MB;
#   * backstepping_tracker waits start_delay_s = 2 s of sim time after the first pose, so
#     the recorder has discovered /reference_pose before the AGV moves and the bag holds
#     the whole trajectory.
# demo.py exits non-zero when the run misses an accuracy target; no sample is written then.
#
#   bags/make_sample.sh [OUTPUT.mcap]     (default bags/demo_loop.mcap)
#   ROS_DOMAIN_ID=N bags/make_sample.sh   (else demo.py reserves a free domain)
set -euo pipefail
cd "$(dirname "$0")/.."
dest=${1:-bags/demo_loop.mcap}
[[ -f install/setup.bash && -d .venv ]] || { echo "run 'make build' first" >&2; exit 1; }
set +u
source .venv/bin/activate
source install/setup.bash
set -u
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
work=out/sample   # the demo's output (bag, figure.png, metrics.json, logs) stays here
rm -rf "$work"
mkdir -p "$work"
python - "$work/stack.yaml" <<'PY'
import sys

import yaml

doc = yaml.safe_load(open("bringup/stack.yaml", encoding="utf-8"))
rec = doc["record"]["ros__parameters"]
rec["exclude_topics"] = [*rec.get("exclude_topics", []), "/slam/path", "/cmd_vel",
                                                "/landmarks/shape"]
rec["chunk_size_bytes"] = 4 << 20
rec["flush_period_s"] = 30.0
doc["backstepping_tracker"]["ros__parameters"]["start_delay_s"] = 2.0
yaml.safe_dump(doc, open(sys.argv[1], "w", encoding="utf-8"), sort_keys=False)
PY
python bringup/demo.py --params-file "$work/stack.yaml" --rate "${SAMPLE_RATE:-1.0}" --output "$work/out" \
  ${ROS_DOMAIN_ID:+--domain-id "$ROS_DOMAIN_ID"}
python - "$work/out/demo.mcap" <<'PY'
import sys

from agv_msgs_py.mcap_io import bag_summary

s = bag_summary(sys.argv[1])
print(f"sample: {s['size_bytes'] / 1e6:.2f} MB, {s['message_count']} messages, "
      f"{s['duration_s']:.1f} s, topics {' '.join(s['topics'])}")
sys.exit(0 if s["size_bytes"] <= 6_000_000 else "sample larger than 6 MB: not copied")
PY
cp "$work/out/demo.mcap" "$dest"
echo "wrote $dest (figure and metrics of the run: $work/out/)"
