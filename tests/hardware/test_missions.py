"""``agiletrack fly --swarm`` and ``fly --avoid`` through the real cflib against
``agiletrack sitl`` (end to end, loopback, small), the sitl's obstacles, and the
missions' bad input: one line, exit 2, nothing sent to any vehicle."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import cli_error_line
from sitl_helpers import Sitl, free_port, run_cli

from agiletrack.experiments.avoid import (
    AvoidConfig,
    ObstacleField,
    make_field,
    obstacles_document,
    save_obstacles,
)
from agiletrack.experiments.swarm import CIRCLE_RADIUS_M, MIN_SEPARATION_M
from agiletrack.hardware.sitl import VirtualCrazyflies

pytest.importorskip("cflib")

QUICK = ("--hold-s", "0.5", "--transit-speed-m-s", "1.0")
FENCE = "--geofence=-0.5,-0.5,0,4,4,2"  # avoid's field starts at the origin


def _uris(sitl, n):
    return ",".join(f"udp://127.0.0.1:{sitl.port + i}" for i in range(n))


@pytest.mark.slow
def test_two_vehicles_fly_the_synchronised_pass_through_cflib(tmp_path):
    sitl = Sitl(tmp_path, "--layout", "swarm", "--firmware", "current", n=2)
    try:
        r = run_cli("fly", "--swarm", "--uris", _uris(sitl, 2), *QUICK, "--json",
                    "--out", tmp_path / "out", "--log", tmp_path / "log.csv", timeout_s=180)
    finally:
        summary = sitl.stop()
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["completed"] and not doc["guard"]["tripped"] and doc["refused"] is None
    assert doc["all_inside_circle"] and doc["min_separation_m"] > MIN_SEPARATION_M
    assert doc["mean_timing_error_s"] < 0.01  # 1 % of the slots' spacing
    for v in doc["vehicles"]:
        assert v["pass_distance_m"] < CIRCLE_RADIUS_M and v["completed"]
        assert v["timing_error_s"] == pytest.approx(abs(v["actual_time_s"]
                                                        - v["planned_time_s"]))
    for name in ("report.json", "top_view.png", "xyz.png"):
        assert (tmp_path / "out" / name).is_file()
    assert (tmp_path / "log.0.csv").is_file() and (tmp_path / "log.1.csv").is_file()
    for v in summary["vehicles"]:
        # (current locks a vehicle whose link closes within 2 s of its motors running, as
        # after fly's single flight: docs/hardware.md#the-missions-fly-swarm-and-fly-avoid)
        assert not v["crashed"] and not v["motors_on"]
        assert v["position_m"][2] < 0.05  # landed


@pytest.mark.slow
def test_the_avoidance_flight_reaches_the_goal_through_cflib(tmp_path):
    field = make_field(AvoidConfig(), 0)
    save_obstacles(tmp_path / "field.json", field)
    sitl = Sitl(tmp_path, "--firmware", "current", "--obstacles", str(tmp_path / "field.json"))
    try:
        r = run_cli("fly", "--avoid", tmp_path / "field.json", "--uri", sitl.uri, FENCE,
                    "--json", "--out", tmp_path / "out", timeout_s=180)
    finally:
        summary = sitl.stop()
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)["avoid"]
    assert rep["reached_goal"] and rep["collisions"] == 0 and rep["success"]
    assert rep["min_clearance_m"] > 0 and rep["n_seen"] > 0 and rep["replans"] > 0
    assert rep["planner_calls"] > 100 and rep["planner_ms"]["p99"] < 10.0
    assert (tmp_path / "out" / "avoid.png").is_file()
    assert summary["collisions"] == 0 and summary["obstacles"] == len(field.centers_m)
    assert summary["vehicles"][0]["min_clearance_m"] > 0


def test_the_sitl_reports_a_collision_once_per_contact():
    port = free_port()
    events = []
    srv = VirtualCrazyflies(2, port=port, start_m=(0.0, 0.0), spacing_m=1.0,
                            obstacles=ObstacleField(np.array([[0.1, 0.0]]), 0.05),
                            on_event=lambda i, t, text: events.append((i, text)))
    try:
        for _ in range(3):
            srv._step(0.0)
        s = srv.summary()
    finally:
        srv.close()
    hits = [(i, text) for i, text in events if text.startswith("collision")]
    assert hits == [(0, hits[0][1])] and "obstacle 0 at (0.10, 0.00) m" in hits[0][1]
    assert s["collisions"] == 1 and s["vehicles"][0]["collisions"] == 1
    assert s["vehicles"][0]["min_clearance_m"] == pytest.approx(0.1 - 0.05 - 0.07)
    assert s["vehicles"][1]["collisions"] == 0


@pytest.fixture(scope="module")
def idle_pair(tmp_path_factory):
    """Two virtual vehicles standing 0.2 m and 0.3 m from the meeting point: no plan."""
    s = Sitl(tmp_path_factory.mktemp("idle"), "--start", "2,1.8", n=2)
    yield s
    s.kill()


def _file(tmp_path, name, doc):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return str(p)


def test_mission_bad_input_is_one_line_and_sends_nothing(idle_pair, tmp_path):
    u = _uris(idle_pair, 2)
    dead = f"udp://127.0.0.1:{free_port()}"
    on_start = obstacles_document(ObstacleField(np.array([[2.0, 1.85]]), 0.05))
    on_goal = obstacles_document(ObstacleField(np.array([[3.5, 3.5]]), 0.05))
    outside = obstacles_document(ObstacleField(np.array([[4.2, 1.0]]), 0.05))
    broken = {"format": "agiletrack-obstacles", "version": 1,
              "obstacles": [{"center_m": [1.0], "radius_m": 0.05}]}
    cases = [
        (("--swarm", "--uris", f"{u.split(',')[0]},{u.split(',')[0]}"), "appears twice"),
        (("--swarm", "--uris", u, "--mocap", "vicon:127.0.0.1", "--bodies", "cf1"),
         "one rigid body per URI: 2 URIs, 1 bodies"),
        (("--swarm", "--uris", f"{u},{dead}"), f"--uris {dead}: cannot connect"),
        (("--swarm", "--uris", u), "no synchronised plan: start layout: vehicle 0 stands 0.20 m"),
        (("--avoid", _file(tmp_path, "s.json", on_start), "--uri", u.split(",")[0]),
         "covers the start"),
        (("--avoid", _file(tmp_path, "g.json", on_goal), "--uri", u.split(",")[0]),
         "covers the goal"),
        (("--avoid", _file(tmp_path, "o.json", outside), "--uri", u.split(",")[0]),
         "is not inside the geofence"),
        (("--avoid", _file(tmp_path, "b.json", broken), "--uri", u.split(",")[0]),
         "obstacles[0].center_m: expected [x, y]"),
    ]
    for args, expect in cases:
        r = run_cli("fly", *args, "--out", tmp_path / "out")
        assert expect in cli_error_line(r, code=2), args
    s = idle_pair.stop()
    # nothing reached a motor: the only setpoints are cflib's own zero at close_link
    # (cflib/crazyflie/__init__.py: close_link sends send_setpoint(0, 0, 0, 0)), which may
    # or may not arrive before the socket closes
    assert all(v["max_thrust_received"] == 0 and v["max_thrust_applied"] == 0
               for v in s["vehicles"])
    assert not any(v["motors_on"] for v in s["vehicles"])


@pytest.mark.parametrize("args, expect", [
    (("--swarm", "--uris", "udp://127.0.0.1:1", "--trajectory", "t.json"), "not with --swarm"),
    (("--swarm",), "--swarm needs --uris"),
    (("--uris", "udp://127.0.0.1:1", "--trajectory", "t.json", "--uri", "udp://127.0.0.1:2"),
     "only with --swarm"),
    (("--uri", "udp://127.0.0.1:1", "--goal", "1,1", "--trajectory", "t.json"),
     "only with --avoid"),
    (("--uri", "udp://127.0.0.1:1", "--avoid", "f.json", "--trajectory", "t.json"),
     "not with --avoid"),
    (("--uri", "udp://127.0.0.1:1", "--obstacle-bodies", "a"), "needs --mocap"),
    (("--uri", "udp://127.0.0.1:1",), "missing: the trajectory"),
    (("--swarm", "--uris", "udp://127.0.0.1:1", "--bodies", "a"), "--bodies needs --mocap"),
])
def test_mission_flags_are_checked_first(args, expect):
    assert expect in cli_error_line(run_cli("fly", *args), code=2)
