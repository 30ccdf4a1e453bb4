"""The Monte Carlo runner (bench/sweep.py, bench/fanout.py, bench/replay.py): serial == Ray
on a 2-worker local cluster, resume after an interruption, failures as rows, bad options."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bench import fanout
from bench import sweep as sw

REPO = Path(__file__).resolve().parents[1]
SAMPLE_BAG = REPO / "bags" / "demo_loop.mcap"
#: A 4 m line from the demo start: a closed-loop run of ~10 s sim, ~0.5 CPU-s.
SHORT = ["backstepping_tracker.trajectory=line", "backstepping_tracker.length_m=4.0",
         "backstepping_tracker.origin_y_m=-3.0"]


def _args(**kw: object) -> argparse.Namespace:
    ns = sw.build_parser().parse_args([])
    ns.param = list(SHORT)
    for k, v in kw.items():
        setattr(ns, k, v)
    return ns


@pytest.fixture(scope="module")
def ray_cluster() -> Iterator[None]:
    """A local 2-worker Ray cluster on 127.0.0.1 for the module."""
    fanout.init_ray(workers=2)
    yield
    fanout.shutdown()


def test_serial_and_ray_give_the_same_rows(tmp_path: Path, ray_cluster: None) -> None:
    args = _args(scenarios="default,hard", seeds=2)
    serial = sw.run_sweep(sw.make_jobs(args, tmp_path / "s"), tmp_path / "s", serial=True)
    ray = sw.run_sweep(sw.make_jobs(args, tmp_path / "r"), tmp_path / "r")
    assert len(serial) == len(ray) == 4
    a = {r["key"]: sw.deterministic(r) for r in serial}
    b = {r["key"]: sw.deterministic(r) for r in ray}
    assert a == b
    assert {r["status"] for r in serial} <= {"ok", "missed"}
    assert all(r["slam_ate_m"] < 0.05 for r in serial)
    assert len({r["worker_pid"] for r in ray}) >= 1
    assert all(r["worker_pid"] != os.getpid() for r in ray)


def test_an_interrupted_sweep_resumes_where_it_stopped(tmp_path: Path,
                                                         ray_cluster: None) -> None:
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "bench.sweep", "--scenarios", "default", "--seeds", "4",
           "--serial", "--out", str(out), *(a for p in SHORT for a in ("--param", p))]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    rows_file = out / sw.ROWS_FILE
    deadline = time.monotonic() + 120.0
    try:
        while time.monotonic() < deadline and len(sw.read_rows(rows_file)) < 1:
            time.sleep(0.1)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    first = sw.read_rows(rows_file)
    assert 1 <= len(first) < 4, "the sweep must be cut short after its first row"
    rows = sw.run_sweep(sw.make_jobs(_args(scenarios="default", seeds=4), out), out,
                        resume=True)
    assert sorted(r["key"] for r in rows) == [f"default/{s}" for s in range(4)]
    assert len(sw.read_rows(rows_file)) == 4  # nothing run twice
    kept = {r["key"]: r for r in rows}
    for r in first:
        assert kept[r["key"]] == r  # what was written stays as written


def _bag_without_ground_truth(src: Path, dst: Path) -> Path:
    from agv_msgs_py.mcap_io import McapWriter, read_messages

    with McapWriter(dst) as w:
        added: set[str] = set()
        for bm in read_messages(src, topics=["/joint_states", "/scan"]):
            if bm.topic not in added:
                w.add_topic(bm.topic, bm.type_name)
                added.add(bm.topic)
            w.write_serialized(bm.topic, bm.data, bm.log_time_ns, bm.publish_time_ns)
    return dst


def test_failures_become_rows_and_the_rest_goes_on(tmp_path: Path, ray_cluster: None) -> None:
    truncated = tmp_path / "truncated.mcap"
    data = SAMPLE_BAG.read_bytes()
    truncated.write_bytes(data[: len(data) // 3])
    no_truth = _bag_without_ground_truth(SAMPLE_BAG, tmp_path / "no_truth.mcap")
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not a bag at all")
    out = tmp_path / "sweep"
    args = _args(scenarios="default", seeds=4, bags=[str(truncated), str(no_truth),
                                                     str(garbage)],
                 fault=["default:1:raise", "default:2:kill-once", "default:3:kill-always"])
    rows = {r["key"]: r for r in sw.run_sweep(sw.make_jobs(args, out), out)}
    assert len(rows) == 7
    assert rows["default/0"]["status"] in ("ok", "missed")
    assert rows["default/1"]["status"] == "error"
    assert "injected fault" in rows["default/1"]["failure"]
    assert rows["default/2"]["status"] in ("ok", "missed")  # Ray re-ran the killed task
    assert rows["default/2"]["attempt"] == 2
    assert rows["default/3"]["status"] == "worker_died"
    by_bag = {Path(r["bag"]).name: r for r in rows.values() if r["bag"]}
    assert by_bag["truncated.mcap"]["status"] == "truncated"
    assert by_bag["truncated.mcap"]["slam_ate_m"] < 0.05  # scored on what was complete
    assert by_bag["no_truth.mcap"]["status"] == "no_ground_truth"
    assert "slam_ate_m" not in by_bag["no_truth.mcap"]
    assert by_bag["garbage.mcap"]["status"] == "error"
    assert "McapError" in by_bag["garbage.mcap"]["failure"]
    summ = sw.summarize(list(rows.values()))
    assert summ["default"]["runs"] == 4 and summ["default"]["failed"] == 2


def test_bad_options_refuse_to_start(capsys: pytest.CaptureFixture[str]) -> None:
    for argv, named in ((["--scenarios", "default,nope"], "nope"),
                        (["--param", "ekf_slam.no_such_thing=3"], "ekf_slam.no_such_thing"),
                        (["--param", "ekf_slam.landmarks.tentative_min_span_s"], "NODE.PARAM=VALUE"),
                        (["--scenarios", "hard:x"], "hard:x"),
                        (["--fault", "default:1:explode"], "explode"),
                        (["--bags", "/no/such.mcap"], "/no/such.mcap")):
        assert sw.main([*argv, "--seeds", "1", "--serial", "--out", "/tmp/never"]) == 2
        assert named in capsys.readouterr().err


def test_the_summary_counts_each_target(tmp_path: Path) -> None:
    def row(seed: int, track: float, slam: float, **kw: object) -> dict[str, object]:
        return {"key": f"s/{seed}", "scenario": "s", "seed": seed, "status": "ok",
                "failure": "", "tracking_rmse_m": track, "tracking_max_m": 2 * track,
                "slam_ate_m": slam, "landmark_rmse_m": 0.01, "mapped_exactly_once": True,
                "spurious": 0, "on_clutter": 0, "nees_mean": 3.0, "cpu_s": 1.0,
                "nees_series": [3.0, 3.0], "nees_series_period_s": 1.0, **kw}

    rows = [row(0, 0.01, 0.01), row(1, 0.04, 0.02, status="missed", spurious=1),
            row(2, 0.02, 0.05, status="missed")]
    s = sw.summarize(rows)["s"]
    assert s["pass"] == {"tracking_rmse_m": 2, "tracking_max_m": 3, "slam_ate_m": 2,
                         "landmark_rmse_m": 3}
    assert s["all_targets"] == 1 and s["spurious_runs"] == 1
    assert s["tracking_rmse_m"][0] == pytest.approx(0.02)
    assert s["tracking_rmse_m"][2] == pytest.approx(0.04)
    table = sw.format_summary(sw.summarize(rows))
    assert "2/3 (67 %)" in table
    figs = sw.save_figures(rows, tmp_path)
    assert [f.name for f in figs] == ["distributions.png", "nees.png"]
    assert all(f.stat().st_size > 10_000 for f in figs)


def test_replay_all_scores_every_bag_of_a_folder(tmp_path: Path) -> None:
    from bench import replay

    bags = tmp_path / "bags"
    (bags / "sub").mkdir(parents=True)
    (bags / "sub" / "demo.mcap").write_bytes(SAMPLE_BAG.read_bytes())
    out = tmp_path / "out"
    assert replay.main([str(bags), "--serial", "--out", str(out),
                        "--params-file", str(REPO / "bringup" / "stack.yaml")]) == 0
    rows = sw.read_rows(out / "rows.jsonl")
    assert len(rows) == 1 and rows[0]["status"] == "ok"
    assert rows[0]["slam_ate_m"] < 0.01  # the sample bag: 0.3 cm (bags/README.md)
    assert rows[0]["mapped"] == 16 and rows[0]["spurious"] == 0
    assert replay.main([str(tmp_path / "nothing_here"), "--serial"]) == 2


def _listening_addresses(pids: set[int]) -> set[str]:
    """Local addresses of the TCP sockets the processes ``pids`` listen on (/proc)."""
    inodes: set[str] = set()
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
        except OSError:
            continue
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:  # LISTEN
                host = f[1].split(":")[0]
                if len(host) == 8:  # IPv4, little-endian hex
                    out.add(".".join(str(int(host[i:i + 2], 16)) for i in (6, 4, 2, 0)))
                else:  # IPv6; an IPv4-mapped one ends in the IPv4 address
                    v4 = host[-8:]
                    mapped = host[:24] == "0000000000000000FFFF0000"
                    out.add(".".join(str(int(v4[i:i + 2], 16)) for i in (6, 4, 2, 0))
                            if mapped else host)
    return out


def _descendants(pid: int) -> set[int]:
    kids: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            kids.setdefault(ppid, []).append(int(d.name))
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for c in kids.get(p, []):
            if c not in out:
                out.add(c)
                todo.append(c)
    return out


def test_the_local_cluster_listens_on_loopback_only(ray_cluster: None) -> None:
    """The GCS, the raylet, the agents and the workers of the local cluster bind 127.0.0.1
    (nothing on 0.0.0.0 or the machine's outward address), and usage statistics are off."""
    ray = fanout.init_ray(workers=2)  # a CLI test above may have shut the module's down
    assert ray._private.worker.global_worker.node.node_ip_address == "127.0.0.1"
    assert os.environ["RAY_USAGE_STATS_ENABLED"] == "0"
    ray.get([ray.remote(lambda: 0).remote() for _ in range(2)])  # workers up
    addresses = _listening_addresses(_descendants(os.getpid()) | {os.getpid()})
    assert addresses, "no listening socket found for the cluster"
    assert addresses == {"127.0.0.1"}, addresses
