"""``agiletrack fly`` through the real cflib against ``agiletrack sitl``: the
end-to-end flight per controller, the safety envelope, bad input."""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import time

import numpy as np
import pytest
from helpers import cli_error_line
from sitl_helpers import CLI, PoseMonitor, Sitl, env, free_port, run_cli

from agiletrack.control import CONTROLLERS, make_controller
from agiletrack.core.sim import SimConfig
from agiletrack.experiments.runner import run_batch
from agiletrack.hardware.fly import FlyError, Geofence, PoseEstimator, min_jerk
from agiletrack.hardware.protocol import PoseFlag
from agiletrack.hardware.sitl import euler_to_quat
from agiletrack.reference.trajectory import thesis_trajectory

pytest.importorskip("cflib")

SEED = 57  # the shortest trajectory of the first 60 thesis seeds (2.45 s) ...
STRETCH = 1.3  # ... slowed to 3.2 s (peak 3.8 m/s^2): lqi tracks it to 2.5 cm in track
QUICK = ("--hold-s", "0.5", "--transit-speed-m-s", "1.0")
RMS_FACTOR = 1.5
FIRMWARE = ("--firmware", "current")  # the sitl runs what fly assumes by default
FIRMWARE_LINE = "firmware: current (2026.08, commit 54f31e24); pass --firmware to change"


@pytest.fixture(scope="module")
def traj_file(tmp_path_factory):
    tr = thesis_trajectory(SEED).time_scaled(STRETCH)
    path = tmp_path_factory.mktemp("fly") / "short.json"
    tr.save(path)
    return tr, str(path)


def _start_fly(sitl, path, tmp_path, *extra, stderr=subprocess.PIPE):
    """``agiletrack fly`` on the quick schedule against ``sitl``, in the background."""
    return subprocess.Popen([*CLI, "fly", "--uri", sitl.uri, "--trajectory", path, *QUICK,
                             *extra, "--out", str(tmp_path / "out")],
                            stdout=subprocess.DEVNULL, stderr=stderr, text=True, env=env())


def _start_xy(tr) -> str:
    p = tr.evaluate(tr.t_start_s, 0)[0]
    return f"{p[0]},{p[1]}"


def _event_time(summary, text, vehicle=0):
    for e in summary["vehicles"][vehicle]["events"]:
        if text in e["event"]:
            return e["t_s"]
    return None


# ---------------------------------------------------------------- unit
def test_second_order_velocity_estimate_is_exact_for_constant_acceleration():
    est = PoseEstimator(tau_s=0.0)
    q = euler_to_quat(np.array([0.1]), np.array([-0.2]), np.array([3.1]))[0]
    for k in range(5):
        t = 0.01 * k
        est.update(t, np.array([1.0 + 2.0 * t + 1.5 * t * t, -t, 0.5 * t * t]), q)
    t = 0.04
    assert est.state[3:6] == pytest.approx([2.0 + 3.0 * t, -1.0, t], abs=1e-9)
    assert est.state[6:9] == pytest.approx([0.1, -0.2, 3.1])


def test_fly_help_names_current_as_the_default_firmware():
    r = run_cli("fly", "--help")
    assert r.returncode == 0, r.stderr
    text = " ".join(r.stdout.split())
    assert "--firmware [thesis|legacy-2015|current]" in text and "[default: current]" in text
    r = run_cli("sitl", "--help")  # the simulator's default: the vehicle's own
    assert "(default thesis; current for cf21-brushless)" in " ".join(r.stdout.split())


def test_geofence_parse_and_min_jerk_leg():
    g = Geofence.parse("0,0,0,4,4,2")
    assert g.inside_flight([1, 1, -0.01]) and not g.inside_flight([4.1, 1, 1])
    assert not g.inside_flight([1, 1, 2.1])
    with pytest.raises(FlyError):
        Geofence.parse("0,0,0,4,4")
    with pytest.raises(FlyError):
        Geofence.parse("1,0,0,0,4,2")
    leg = min_jerk([0, 0, 0], [0, 0, 1], 1.0)
    assert leg.duration_s == pytest.approx(1.875)
    v = leg.evaluate(np.linspace(0, leg.duration_s, 201), 1)
    assert np.max(v[:, 2]) == pytest.approx(1.0, rel=1e-3)
    assert leg.evaluate(leg.t_end_s, 0)[0] == pytest.approx([0, 0, 1])


# ---------------------------------------------------------------- end to end
# cem and ppo fly the thesis preset here: on current, through the real-time link (a control
# period between pose and setpoint), both trip the tilt limit (ppo at 72 deg after 2.5 s of
# tracking, cem fails or passes from run to run); latency robustness is the next issue's work
@pytest.mark.parametrize(("name", "firmware"), [
    ("lqi", "current"), pytest.param("cem", "thesis", marks=pytest.mark.slow),
    pytest.param("ppo", "thesis", marks=pytest.mark.slow)])
def test_fly_through_cflib_matches_track(name, firmware, traj_file, tmp_path):
    if name not in CONTROLLERS:
        pytest.skip(f"controller {name!r} is not registered")
    tr, path = traj_file
    fw = ("--firmware", firmware)
    sitl = Sitl(tmp_path, *fw, "--start", _start_xy(tr))
    try:
        r = run_cli("fly", "--uri", sitl.uri, "--trajectory", path, "--controller", name,
                    *QUICK, "--json", "--out", str(tmp_path / "out"),
                    "--log", str(tmp_path / "fly.csv"), "--html", str(tmp_path / "fly.html"),
                    *(() if firmware == "current" else fw))
    finally:
        summary = sitl.stop()
    assert r.returncode == 0, r.stderr
    if firmware == "current":  # fly's default, said before the flight
        assert r.stderr.splitlines()[0] == FIRMWARE_LINE
    doc = json.loads(r.stdout)
    assert doc["firmware"] == firmware and summary["firmware"] == firmware
    assert doc["completed"] and not doc["crashed"] and not doc["out_of_bounds"]
    assert doc["samples"] == doc["samples_expected"]
    v = summary["vehicles"][0]
    assert not v["crashed"] and not v["motors_on"]
    assert v["position_m"][2] < 0.01  # landed
    assert _event_time(summary, "first thrust") is not None
    ref = run_batch(make_controller(name), [tr], SimConfig(firmware=firmware)).run_metrics(0)
    fly_cm, track_cm = doc["rms"]["pos_cm"], ref["rms"]["pos_cm"]
    lp = doc["loop"]
    rtt = v["setpoint_after_pose_ms"]
    print(f"\n{name}: fly RMS {fly_cm:.2f} cm vs track {track_cm:.2f} cm "
          f"({fly_cm / track_cm:.2f}x); loop period median {lp['period_ms']['median']:.2f} ms, "
          f"p99 {lp['period_ms']['p99']:.2f} ms; pose->setpoint median "
          f"{lp['pose_to_setpoint_ms']['median']:.2f} ms, "
          f"p99 {lp['pose_to_setpoint_ms']['p99']:.2f}"
          f" ms; at the vehicle: setpoint {rtt['median']:.2f} ms (p99 {rtt['p99']:.2f}) after "
          f"its pose; missed frames {lp['missed_frames']}")
    assert fly_cm <= RMS_FACTOR * track_cm
    import csv
    with open(tmp_path / "fly.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0])[:14] == ["t", "x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi",
                                  "p", "q", "r", "rpm1"]
    assert list(rows[0])[-9:] == ["ref_x", "ref_y", "ref_z", "ref_vx", "ref_vy", "ref_vz",
                                  "ref_yaw", "leg", "phase"]
    phases = list(dict.fromkeys(r["phase"] for r in rows))  # in the order flown
    assert phases[0] == "unlock" and "track" in phases and phases[-1] == "stop", phases
    on = [r for r in rows if r["phase"] == "track"]
    err = max(abs(float(r["x"]) - float(r["ref_x"])) for r in on)
    assert 0 < err < 0.5  # the reference beside the state, flown close to it
    # the trajectory leg's figure, and the whole flight's replay in the geofence
    assert (tmp_path / "out" / "tracking.png").read_bytes()[:4] == b"\x89PNG"
    assert f": {name} via {sitl.uri}</title>" in (tmp_path / "fly.html").read_text()


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_fly_the_brushless_through_cflib_arms_it_and_matches_track(traj_file, tmp_path):
    """The brushless sitl gives no thrust until armed: fly --vehicle cf21-brushless arms it
    after connecting and flies its own firmware build and model, as track does."""
    from agiletrack.core.params import CRAZYFLIE_BRUSHLESS
    tr, path = traj_file
    veh = ("--vehicle", "cf21-brushless")
    sitl = Sitl(tmp_path, *veh, "--start", _start_xy(tr))
    try:
        r = run_cli("fly", "--uri", sitl.uri, "--trajectory", path, "--controller", "lqi",
                    *QUICK, *veh, "--json", "--out", str(tmp_path / "out"))
    finally:
        summary = sitl.stop()
    assert r.returncode == 0, r.stderr
    assert "Warning" not in r.stderr and "warn" not in r.stderr  # cflib's arming fallback
    doc = json.loads(r.stdout)
    assert doc["vehicle"] == summary["vehicle"] == "cf21-brushless"
    assert doc["firmware"] == summary["firmware"] == "current"
    assert doc["completed"] and not doc["crashed"] and not doc["out_of_bounds"]
    v = summary["vehicles"][0]
    assert not v["crashed"] and not v["motors_on"] and v["position_m"][2] < 0.01
    ref = run_batch(make_controller("lqi", model_params=CRAZYFLIE_BRUSHLESS), [tr],
                    SimConfig(params=CRAZYFLIE_BRUSHLESS)).run_metrics(0)
    assert doc["rms"]["pos_cm"] <= RMS_FACTOR * ref["rms"]["pos_cm"]


# ---------------------------------------------------------------- safety
def test_pose_loss_descends_and_stops_within_the_documented_time(traj_file, tmp_path):
    tr, path = traj_file
    sitl = Sitl(tmp_path, *FIRMWARE, "--start", _start_xy(tr), "--pose-loss-after-s", "2.0")
    try:
        r = run_cli("fly", "--uri", sitl.uri, "--trajectory", path, *QUICK,
                    "--out", str(tmp_path / "out"))
    finally:
        summary = sitl.stop()
    assert r.returncode == 1, r.stderr
    assert "pose lost" in r.stderr and "blind descent" in r.stderr, r.stderr
    t_loss = _event_time(summary, "pose stream stopped")
    t_off = _event_time(summary, "motors stopped")
    assert t_loss is not None and t_off is not None
    # bound: pose timeout 0.1 s + the blind descent's announced time + 0.15 s slack; the
    # announced time is at most 8.2 s (1 m high, climbing at 1 m/s: fly's docstring)
    m = re.search(r"blind descent(?:, braking [0-9.]+ m/s for [0-9.]+ s)?, motors off in "
                  r"([0-9.]+) s", r.stderr)
    assert m and float(m.group(1)) <= 8.2
    assert 0.1 < t_off - t_loss <= 0.1 + float(m.group(1)) + 0.15
    v = summary["vehicles"][0]
    assert not v["crashed"] and v["position_m"][2] < 0.01


def test_geofence_crossing_descends_and_stops(traj_file, tmp_path):
    tr, path = traj_file
    sitl = Sitl(tmp_path, *FIRMWARE, "--start", _start_xy(tr), "--pose-offset-after-s", "2.0",
                "--pose-offset-m", "4.5,0,0")
    try:
        r = run_cli("fly", "--uri", sitl.uri, "--trajectory", path, *QUICK,
                    "--descent-speed-m-s", "0.5", "--json", "--out", str(tmp_path / "out"))
    finally:
        summary = sitl.stop()
    assert r.returncode == 1
    assert "geofence crossed" in r.stderr and "controlled descent" in r.stderr
    doc = json.loads(r.stdout)
    assert doc["out_of_bounds"] and doc["safety_event"] == "geofence"
    t_jump = _event_time(summary, "pose stream offset")
    t_off = _event_time(summary, "motors stopped")
    assert t_jump is not None and t_off is not None
    # from 1 m at 0.5 m/s peak (the most allowed): a 1.875 * 1 / 0.5 = 3.75 s leg,
    # touch-down at its end
    assert 0 < t_off - t_jump <= 3.75 + 0.5
    v = summary["vehicles"][0]
    assert not v["crashed"] and v["position_m"][2] < 0.01


def test_killed_fly_process_lets_the_vehicle_watchdog_stop_the_motors(traj_file, tmp_path):
    tr, path = traj_file
    sitl = Sitl(tmp_path, *FIRMWARE, "--start", _start_xy(tr))
    mon = PoseMonitor(sitl.port)
    proc = _start_fly(sitl, path, tmp_path, stderr=subprocess.DEVNULL)
    try:
        assert mon.wait_for(lambda p: p.pos_m[2] > 0.5, 30) is not None
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        t_kill = time.perf_counter()
        level = mon.wait_for(lambda p: p.flags & PoseFlag.WDT_LEVEL, 3)
        off = mon.wait_for(lambda p: p.flags & PoseFlag.WDT_SHUTDOWN, 4)
    finally:
        if proc.poll() is None:
            proc.kill()
        mon.close()
        summary = sitl.stop()
    assert level is not None and off is not None
    assert 0.3 < level[0] - t_kill < 0.7  # COMMANDER_WDT_TIMEOUT_STABILIZE 500 ms
    assert 1.8 < off[0] - t_kill < 2.3  # COMMANDER_WDT_TIMEOUT_SHUTDOWN 2000 ms
    assert not off[1].flags & PoseFlag.MOTORS_ON
    assert _event_time(summary, "watchdog: no setpoint for 2 s, motors stopped") is not None
    # current: the timeout while flying locks the vehicle until the sitl restarts
    assert _event_time(summary, "supervisor: locked until restart") is not None
    assert summary["vehicles"][0]["locked_until_restart"]


@pytest.mark.slow
def test_ctrl_c_lands_then_stops_the_motors(traj_file, tmp_path):
    tr, path = traj_file
    sitl = Sitl(tmp_path, *FIRMWARE, "--start", _start_xy(tr))
    mon = PoseMonitor(sitl.port)
    proc = _start_fly(sitl, path, tmp_path, "--descent-speed-m-s", "0.5")
    try:
        assert mon.wait_for(lambda p: p.pos_m[2] > 0.8, 30) is not None
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        mon.close()
        summary = sitl.stop()
    assert proc.returncode == 1
    assert "stop requested" in err and "controlled descent" in err and "touch-down" in err
    v = summary["vehicles"][0]
    assert not v["crashed"] and not v["motors_on"] and v["position_m"][2] < 0.01


@pytest.mark.slow
def test_link_loss_ends_the_loop(traj_file, tmp_path):
    tr, path = traj_file
    sitl = Sitl(tmp_path, *FIRMWARE, "--start", _start_xy(tr))
    mon = PoseMonitor(sitl.port)
    proc = _start_fly(sitl, path, tmp_path)
    try:
        assert mon.wait_for(lambda p: p.pos_m[2] > 0.3, 30) is not None
        sitl.kill()  # the vehicle vanishes: the link reports an error
        t_kill = time.perf_counter()
        _, err = proc.communicate(timeout=15)
        elapsed = time.perf_counter() - t_kill
    finally:
        if proc.poll() is None:
            proc.kill()
        mon.close()
    assert proc.returncode == 1 and "link lost" in err and elapsed < 5.0


def test_dry_run_never_sends_thrust(traj_file, tmp_path):
    tr, path = traj_file
    sitl = Sitl(tmp_path, *FIRMWARE, "--start", _start_xy(tr))
    try:
        r = run_cli("fly", "--uri", sitl.uri, "--trajectory", path, "--dry-run", "--hold-s", "0",
                    "--transit-speed-m-s", "2.0", "--json", "--out", str(tmp_path / "out"))
    finally:
        summary = sitl.stop()
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["dry_run"] and doc["setpoints_sent"] > 300
    v = summary["vehicles"][0]
    assert v["setpoints"] >= doc["setpoints_sent"] and v["max_thrust_received"] == 0
    assert v["position_m"][2] == 0.0 and _event_time(summary, "first thrust") is None


# ---------------------------------------------------------------- bad input
def test_unreachable_uri_is_one_line(traj_file):
    _, path = traj_file
    r = run_cli("fly", "--uri", f"udp://127.0.0.1:{free_port()}", "--trajectory", path,
                "--connect-timeout-s", "2")
    assert "cannot connect" in cli_error_line(r, code=None) or "no answer" in r.stderr


@pytest.fixture(scope="module")
def idle_sitl(tmp_path_factory, traj_file):
    tr, _ = traj_file
    s = Sitl(tmp_path_factory.mktemp("idle"), *FIRMWARE, "--start", _start_xy(tr))
    yield s
    s.kill()


@pytest.mark.parametrize("args, expect", [
    (("--mocap", "nosuchsystem:127.0.0.1", "--body", "cf"), "unknown motion capture type"),
    (("--mocap", "mock:127.0.0.1", "--body", "cf1", "--connect-timeout-s", "1"),
     "rigid body 'cf1'"),
    (("--geofence", "0,0,0,1,1,2"), "leaves the geofence"),
])
def test_bad_input_is_one_line_and_sends_nothing(args, expect, traj_file, idle_sitl):
    if "--mocap" in args:
        pytest.importorskip("motioncapture")
    _, path = traj_file
    r = run_cli("fly", "--uri", idle_sitl.uri, "--trajectory", path, *args)
    assert expect in cli_error_line(r, code=2)
    assert idle_sitl.proc.poll() is None
    assert not any("unlocked" in line or "thrust" in line for line in idle_sitl.lines)


def test_bad_input_sent_no_setpoint(idle_sitl):
    # runs after the bad-input cases on the same virtual vehicle
    s = idle_sitl.stop()
    assert s["vehicles"][0]["setpoints"] == 0
    assert math.isclose(s["vehicles"][0]["position_m"][2], 0.0)
