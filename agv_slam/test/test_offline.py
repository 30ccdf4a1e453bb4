"""slam_offline: same pipeline as the node, deterministic output, clean failures."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore

from agv_hw_sim.lidar import LidarConfig
from agv_hw_sim.record_core import log_time_custom_data
from agv_msgs_py.conventions import FRAME_LASER, LEFT_WHEEL_JOINT, RIGHT_WHEEL_JOINT
from agv_msgs_py.conversions import (
    landmark_array_to_points,
    make_joint_state,
    make_scan,
    odometry_to_planar,
)
from agv_msgs_py.geometry import compose, quaternion_to_yaw
from agv_msgs_py.mcap_io import McapWriter, deserialize, read_bag_metadata, read_messages
from agv_msgs_py.tf import StampedTransform, TransformBuffer
from agv_slam.detector_base import DetectorConfig
from agv_slam.offline import main, replay
from tests.support import evaluation as ev

MS = 1_000_000


@pytest.fixture(scope="module")
def lap() -> ev.LapData:
    return ev.simulated_lap(seed=1, keep_scans=True, duration_s=30.0)  # straight + corner


@pytest.fixture(scope="module")
def bag(lap: ev.LapData, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A bag as `record` writes it: log time = receive time a little after the stamp."""
    path = tmp_path_factory.mktemp("bags") / "lap.mcap"
    las = LidarConfig()
    events = []
    for k, t in enumerate(lap.wheel_stamps_ns):
        msg = make_joint_state(int(t), [LEFT_WHEEL_JOINT, RIGHT_WHEEL_JOINT],
                               [lap.left[k], lap.right[k]], [lap.left_rate[k], lap.right_rate[k]])
        events.append((int(t) + 2 * MS, "/joint_states", msg))
    for k, t in enumerate(lap.det_stamps_ns):
        msg = make_scan(int(t), FRAME_LASER, lap.scans[k], las.angle_min_rad, las.resolution_rad,
                        las.min_range_m, las.max_range_m, scan_time=1.0 / las.rate_hz)
        events.append((int(t) + 1 * MS, "/scan", msg))
    events.sort(key=lambda e: (e[0], e[1]))
    with McapWriter(path, custom_data=log_time_custom_data(use_sim_time=True)) as w:
        for log_ns, topic, msg in events:
            w.write_message(topic, msg, log_ns)
    return path


def _odom(path: Path) -> tuple[np.ndarray, np.ndarray, list[int]]:
    poses, covs, stamps = [], [], []
    for bm in read_messages(path, topics=["/slam/odom"]):
        p = odometry_to_planar(deserialize(bm))
        poses.append(p.pose)
        covs.append(p.covariance)
        stamps.append(p.stamp_ns)
    return np.array(poses), np.array(covs), stamps


def test_replay_is_the_pipeline_and_meets_accuracy(lap: ev.LapData, bag: Path,
                                                   tmp_path: Path) -> None:
    cfg = ev.lap_config()
    out = tmp_path / "out.mcap"
    res = replay(str(bag), str(out), cfg, DetectorConfig())
    assert res.landmark_source == "scan"
    poses, covs, stamps = _odom(out)
    assert stamps == [int(t) for t in lap.wheel_stamps_ns]
    ref = ev.run_pipeline(lap, cfg)  # detections computed in the lap generator
    assert np.allclose(poses, ref.poses, atol=1e-12)
    assert np.allclose(covs, ref.covariances, atol=1e-15)
    assert ev.position_rmse(poses, lap.true_poses) <= 0.03
    lms = [deserialize(b) for b in read_messages(out, topics=["/slam/landmarks"])]
    assert lms and len(lms[-1].poses) == ref.landmarks.shape[0] == res.n_landmarks
    n_landmark_msgs = sum(1 for _ in read_messages(out, topics=["/landmarks"]))
    assert n_landmark_msgs == lap.det_stamps_ns.size
    print(f"slam_offline speed: {res.speed_x_real_time:.0f}x real time "
          f"({res.bag_duration_s:.1f} s in {res.wall_s:.2f} s)")


def test_same_input_gives_byte_identical_output(bag: Path, tmp_path: Path) -> None:
    # Same file name in two folders: the rosbag2 metadata record holds the file's own name.
    a, b = tmp_path / "a" / "out.mcap", tmp_path / "b" / "out.mcap"
    a.parent.mkdir()
    b.parent.mkdir()
    assert main([str(bag), str(a)]) == 0
    assert main([str(bag), str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()
    # Its rosbag2 metadata: the file's counts and span; log times are the input's (sim time).
    meta = read_bag_metadata(a)
    assert meta is not None
    out = list(read_messages(a))
    assert meta["message_count"] == len(out)
    assert meta["starting_time"]["nanoseconds_since_epoch"] == out[0].log_time_ns
    assert meta["duration"]["nanoseconds"] == out[-1].log_time_ns - out[0].log_time_ns
    assert {t["topic_metadata"]["name"]: t["message_count"]
            for t in meta["topics_with_message_count"]} == {
        t: sum(1 for m in out if m.topic == t) for t in ("/slam/odom", "/slam/landmarks",
                                                          "/landmarks", "/tf", "/tf_static")}
    assert meta["custom_data"] == {"agv.log_time": "input_log_time", "agv.clock": "sim_time",
                                   "agv.source_bag": "lap.mcap"}
    in_log = {m.log_time_ns for m in read_messages(bag)}
    assert {m.log_time_ns for m in out} <= in_log


def test_recorded_landmarks_give_the_same_estimate_as_the_scans(bag: Path, tmp_path: Path
                                                                ) -> None:
    from_scan = tmp_path / "scan.mcap"
    replay(str(bag), str(from_scan), ev.lap_config(), DetectorConfig())
    # A bag with /joint_states and the detector's /landmarks only (no scans).
    lm_bag = tmp_path / "landmarks_only.mcap"
    with McapWriter(lm_bag) as w:
        msgs = list(read_messages(bag, topics=["/joint_states"]))
        msgs += list(read_messages(from_scan, topics=["/landmarks"]))
        for bm in sorted(msgs, key=lambda m: (m.log_time_ns, m.topic)):
            w.add_topic(bm.topic, bm.type_name)
            w.write_serialized(bm.topic, bm.data, bm.log_time_ns, bm.publish_time_ns)
    out = tmp_path / "bag.mcap"
    res = replay(str(lm_bag), str(out), ev.lap_config(), DetectorConfig())
    assert res.landmark_source == "bag"
    assert np.array_equal(_odom(out)[0], _odom(from_scan)[0])


def test_cli_prints_throughput(bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
                               ) -> None:
    assert main([str(bag), str(tmp_path / "o.mcap")]) == 0
    text = capsys.readouterr().out
    assert "x real time" in text and "landmarks" in text


def test_throughput_floor(bag: Path, tmp_path: Path) -> None:
    """Throughput on the default 25 Hz LMS + 50 Hz encoders (printed; floor asserted).

    make bench measures ~60-80× real time (per CPU-second, bench/bench_offline.py,
    docs/results/bench.md)
    on the shared 2-core box — bounded by the mcap reader (~0.15 s of ~1.2 s per 80 s of
    bag), the detector (~0.17 s) and the per-event Python of the EKF pipeline (~0.55 s) —
    so the test guards a regression floor of 2× (it must hold even with the box
    overloaded by parallel test runs) and prints the number.
    """
    best = max(replay(str(bag), str(tmp_path / f"t{k}.mcap"), ev.lap_config(),
                      DetectorConfig()).speed_x_real_time for k in range(2))
    print(f"slam_offline: {best:.0f}x real time")
    assert best >= 2.0, f"{best:.0f}x real time"


def test_missing_or_corrupt_input_is_one_line_and_exit_1(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    assert main([str(tmp_path / "nope.mcap"), str(tmp_path / "o.mcap")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("slam_offline: error:") and "\n" not in err
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"this is not an mcap file at all" * 10)
    assert main([str(garbage), str(tmp_path / "o.mcap")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("slam_offline: error:") and "\n" not in err


def test_bag_without_joint_states_is_refused(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "scans_only.mcap"
    las = LidarConfig()
    with McapWriter(p) as w:
        w.write_message("/scan", make_scan(0, FRAME_LASER, np.full(las.beam_count, math.inf),
                                           las.angle_min_rad, las.resolution_rad, 0.05, 20.0), 0)
    assert main([str(p), str(tmp_path / "o.mcap")]) == 1
    assert "no /joint_states" in capsys.readouterr().err


def test_bad_parameter_file_exits_2(bag: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    params = tmp_path / "p.yaml"
    params.write_text("ekf_slam:\n  ros__parameters:\n    noise:\n      range_sigma_m: -1.0\n")
    assert main([str(bag), str(tmp_path / "o.mcap"), "--params-file", str(params)]) == 2
    assert "noise.range_sigma_m" in capsys.readouterr().err
    params.write_text("ekf_slam:\n  ros__parameters:\n    range_sigma: 0.01\n")  # typo
    assert main([str(bag), str(tmp_path / "o.mcap"), "--params-file", str(params)]) == 2


def test_stack_params_file_is_accepted(bag: Path, tmp_path: Path) -> None:
    stack = Path(__file__).resolve().parents[2] / "bringup" / "stack.yaml"
    assert main([str(bag), str(tmp_path / "o.mcap"), "--params-file", str(stack)]) == 0


def test_help_works_without_dds(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "byte-identical" in capsys.readouterr().out


def test_output_holds_the_tf_tree_read_with_rosbags(lap: ev.LapData, bag: Path,
                                                    tmp_path: Path) -> None:
    """/tf: map → odom ∘ odom → base_link is /slam/odom at the joint-state stamps (the first
    estimate of a stamp, as the node publishes /tf with it); /tf_static: the laser mount."""
    cfg = ev.lap_config(laser_mount_y_m=0.02, timing__transform_tolerance_s=0.05)
    out = tmp_path / "out.mcap"
    replay(str(bag), str(out), cfg, DetectorConfig())
    store = get_typestore(Stores.ROS2_JAZZY)

    def planar(t: object) -> tuple[int, str, str, tuple[float, float, float]]:
        h, tr, q = t.header, t.transform.translation, t.transform.rotation  # type: ignore[attr-defined]
        return (h.stamp.sec * 10**9 + h.stamp.nanosec, h.frame_id, t.child_frame_id,  # type: ignore[attr-defined]
                (tr.x, tr.y, quaternion_to_yaw(q.x, q.y, q.z, q.w)))

    tf, static, odom = [], [], {}
    with RosbagsReader(out) as reader:
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
        for conn, log_ns, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == "/tf":
                tf.append((log_ns, [planar(t) for t in msg.transforms]))
            elif conn.topic == "/tf_static":
                static.append([planar(t) for t in msg.transforms])
            elif conn.topic == "/slam/odom":
                st = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                q = msg.pose.pose.orientation
                odom.setdefault(st, (msg.pose.pose.position.x, msg.pose.pose.position.y,
                                     quaternion_to_yaw(q.x, q.y, q.z, q.w)))
    assert qos["/tf_static"].durability.name == "TRANSIENT_LOCAL"
    assert [[(p, c, pose) for _, p, c, pose in s] for s in static] == [
        [("base_link", "laser", (cfg.robot.laser_mount_x_m, 0.02, 0.0))]]
    assert [ob[0] for _, (_, ob) in tf] == [int(t) for t in lap.wheel_stamps_ns]
    buf = TransformBuffer(cache_ns=10**12)
    worst = 0.0
    for _, (mo, ob) in tf:
        assert (mo[1:3], ob[1:3]) == (("map", "odom"), ("odom", "base_link"))
        assert mo[0] == ob[0] + 50 * MS  # map → odom future-dated by the tolerance
        chain = compose(mo[3], ob[3])
        want = odom[ob[0]]
        worst = max(worst, abs(chain[0] - want[0]), abs(chain[1] - want[1]),
                    abs(math.remainder(chain[2] - want[2], 2 * math.pi)))
        for stamp, parent, child, pose in (mo, ob):
            buf.set_transform(StampedTransform(stamp, parent, child, pose))
    assert worst < 1e-12, worst
    buf.set_transform(StampedTransform(0, "base_link", "laser", static[0][0][3]), static=True)
    # A lookup through the buffer at a stamp where map → odom has settled: the SLAM pose ∘
    # mount (map → odom interpolated within its future-dated samples).
    t_mid = int(lap.wheel_stamps_ns[len(lap.wheel_stamps_ns) // 2])
    laser = buf.lookup("map", "laser", t_mid)
    ref = compose(odom[t_mid], (cfg.robot.laser_mount_x_m, 0.02, 0.0))
    assert np.hypot(*(laser[:2] - ref[:2])) < 2e-3


def test_publish_tf_false_leaves_tf_out(bag: Path, tmp_path: Path) -> None:
    out = tmp_path / "out.mcap"
    replay(str(bag), str(out), ev.lap_config(outputs__publish_tf=False, outputs__publish_laser_tf=False),
           DetectorConfig())
    topics = {m.topic for m in read_messages(out)}
    assert topics == {"/slam/odom", "/slam/landmarks", "/landmarks"}


def test_save_map_writes_the_final_map_and_localization_replays_on_it(
        bag: Path, tmp_path: Path) -> None:
    from agv_slam.map_file import load_map

    map_path = tmp_path / "lap_map.yaml"
    assert main([str(bag), str(tmp_path / "m.mcap"), "--save-map", str(map_path)]) == 0
    m = load_map(map_path)
    final = landmark_array_to_points(deserialize(list(read_messages(
        tmp_path / "m.mcap", topics=["/slam/landmarks"]))[-1]))
    # the filter's final map: the last one published (at most every 0.5 s) within 2 mm
    assert m.n_landmarks == final.shape[0] >= 6
    assert np.max(np.abs(m.landmarks - final)) < 2e-3
    # the same bag in localization mode on that map: no map change, every landmark kept
    params = tmp_path / "loc.yaml"
    params.write_text(f"ekf_slam:\n  ros__parameters:\n    mode: localization\n"
                      f"    map:\n      file: {map_path}\n")
    assert main([str(bag), str(tmp_path / "l.mcap"), "--params-file", str(params)]) == 0
    maps = [landmark_array_to_points(deserialize(bm))
            for bm in read_messages(tmp_path / "l.mcap", topics=["/slam/landmarks"])]
    assert maps and all(np.array_equal(x, m.landmarks) for x in maps)
    # an unwritable target: one line, exit 2
    assert main([str(bag), str(tmp_path / "x.mcap"), "--save-map",
                 str(tmp_path / "m.mcap" / "no_dir" / "f.yaml")]) == 2


def test_the_replay_accounts_its_cpu_per_window_of_bag_time(lap: ev.LapData, bag: Path,
                                                            tmp_path: Path) -> None:
    # mapping from a known start: 10 s windows that tile the bag's log time, none searching;
    # localization on that run's map with no start pose: the first window searches
    from agv_slam import offline

    cfg = ev.lap_config()
    map_path = tmp_path / "lap_map.yaml"
    res = replay(str(bag), str(tmp_path / "out.mcap"), dataclasses.replace(
        cfg, map=dataclasses.replace(cfg.map, save_file=str(map_path))), DetectorConfig())
    w = res.windows
    assert len(w) == math.ceil(res.bag_duration_s / offline.WINDOW_S)
    assert [x.start_s for x in w] == pytest.approx([offline.WINDOW_S * k for k in range(len(w))])
    assert math.isclose(sum(x.bag_s for x in w), res.bag_duration_s, abs_tol=1e-6)
    assert all(x.cpu_s >= 0.0 for x in w) and not any(x.searching for x in w)
    assert sum(x.cpu_s for x in w) + res.startup_cpu_s == pytest.approx(res.cpu_s, abs=1e-3)
    slow = res.slowest_window()
    assert slow is not None and slow.bag_s >= 0.5 * offline.WINDOW_S
    assert res.slowest_window(searching=True) is None
    assert map_path.exists()
    loc = dataclasses.replace(cfg, mode="localization", initial_sigma_xy_m=1e3,
                              initial_sigma_yaw_rad=math.pi,
                              map=dataclasses.replace(cfg.map, file=str(map_path)))
    lost = replay(str(bag), str(tmp_path / "loc.mcap"), loc, DetectorConfig())
    assert lost.windows[0].searching
    assert lost.slowest_window(searching=True) is not None
