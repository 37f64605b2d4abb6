"""The virtual Crazyflie: real cflib connects, the commander rules of the
firmware, the pose stream, several vehicles."""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest
from helpers import cli_error_line
from sitl_helpers import free_port, run_cli

from agiletrack.hardware.sitl import (
    MAX_THRUST_PWM,
    POSE_PORT_OFFSET,
    POSE_SUBSCRIBE,
    WDT_TIMEOUT_SHUTDOWN_S,
    WDT_TIMEOUT_STABILIZE_S,
    Commander,
    PoseFlag,
    VirtualCrazyflies,
    euler_to_quat,
    quat_to_euler,
    unpack_pose,
)

cflib = pytest.importorskip("cflib")


@pytest.fixture
def server():
    """In-process virtual Crazyflies serving in a thread; yields the object."""
    started = []

    def make(n=1, **kw):
        srv = VirtualCrazyflies(n, port=free_port_block(n), **kw)
        stop = threading.Event()
        th = threading.Thread(target=srv.serve, kwargs={"should_stop": stop.is_set}, daemon=True)
        th.start()
        started.append((srv, stop, th))
        return srv

    yield make
    for srv, stop, th in started:
        stop.set()
        th.join(timeout=5)
        srv.close()


def free_port_block(n: int) -> int:
    for _ in range(100):
        p = free_port()
        try:
            socks = []
            for i in range(n):
                for q in (p + i, p + i + POSE_PORT_OFFSET):
                    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    socks.append(s)
                    s.bind(("127.0.0.1", q))
        except OSError:
            continue
        else:
            return p
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free port block")


def _connect(uri, cache=None):
    import cflib.crtp
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
    cflib.crtp.init_drivers()
    return SyncCrazyflie(uri, cf=Crazyflie(rw_cache=cache))


def test_sync_crazyflie_connects_and_reads_params(server, tmp_path):
    srv = server()
    cache = tmp_path / "cache"
    for _ in range(2):  # the second connection takes the TOCs from cflib's cache
        with _connect(srv.uris()[0], str(cache)) as scf:
            scf.wait_for_params()
            assert scf.cf.param.get_value("sitl.vehicle") == "0"
            assert scf.cf.param.get_value("commander.enHighLevel") == "0"
            assert scf.cf.platform.get_protocol_version() >= 4
    names = sorted(p.name for p in cache.glob("*.json"))
    assert len(names) == 2  # one per TOC (log, param), named by the CRC


def test_setpoints_pitch_sign_thrust_lock_and_limits(server):
    srv = server()
    c = srv.vehicles[0].commander
    with _connect(srv.uris()[0]) as scf:
        cmd = scf.cf.commander
        cmd.send_setpoint(1.0, 5.0, 10.0, 40000)  # before the unlock: thrust stays 0
        time.sleep(0.05)
        assert c.sp[3] == 0.0
        assert c.sp[1] == pytest.approx(5.0)  # cflib negates pitch on the wire, sitl undoes it
        assert c.sp[0] == pytest.approx(1.0) and c.sp[2] == pytest.approx(10.0)
        cmd.send_setpoint(0, 0, 0, 0)
        cmd.send_setpoint(0, 0, 0, 40000)
        time.sleep(0.05)
        assert c.sp[3] == 40000.0
        cmd.send_setpoint(0, 0, 0, 65000)
        time.sleep(0.05)
        assert c.sp[3] == MAX_THRUST_PWM
        cmd.send_setpoint(0, 0, 0, 999)
        time.sleep(0.05)
        assert c.sp[3] == 0.0
        cmd.send_stop_setpoint()
        time.sleep(0.05)
        assert not np.any(c.sp)


def test_commander_watchdog_levels_then_stops_and_relocks():
    c = Commander()
    c.on_rpyt(0, 0, 0, 0, 0.0)
    c.on_rpyt(10.0, -4.0, 20.0, 45000, 0.1)
    sp, flags = c.in_force(0.1 + WDT_TIMEOUT_STABILIZE_S - 0.01)
    assert flags == 0 and sp.tolist() == [10.0, 4.0, 20.0, 45000.0]
    sp, flags = c.in_force(0.1 + WDT_TIMEOUT_STABILIZE_S + 0.01)
    assert flags and sp.tolist() == [0.0, 0.0, 0.0, 45000.0]  # level off, thrust kept
    sp, flags = c.in_force(0.1 + WDT_TIMEOUT_SHUTDOWN_S + 0.01)
    assert sp.tolist() == [0.0, 0.0, 0.0, 0.0]  # motors off
    c.on_rpyt(0, 0, 0, 45000, 5.0)  # after the priority dropped, thrust is locked again
    assert c.in_force(5.0)[0][3] == 0.0
    c.on_rpyt(0, 0, 0, 0, 5.01)
    c.on_rpyt(0, 0, 0, 45000, 5.02)
    assert c.in_force(5.02)[0][3] == 45000.0
    c.on_notify_stop(100, 6.0)
    assert c.in_force(6.05)[0][3] == 45000.0
    assert c.in_force(6.11)[0][3] == 0.0


def test_pose_stream_layout_and_quaternions(server):
    srv = server(start_m=(1.5, 2.5))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.connect(("127.0.0.1", srv.port + POSE_PORT_OFFSET))
    s.settimeout(1.0)
    s.send(POSE_SUBSCRIBE)
    poses = [unpack_pose(s.recv(128)) for _ in range(3)]
    s.close()
    assert all(p is not None for p in poses)
    assert poses[1].seq == poses[0].seq + 1
    assert poses[1].t_s - poses[0].t_s == pytest.approx(0.01)
    assert poses[0].pos_m.tolist() == pytest.approx([1.5, 2.5, 0.0])
    assert poses[0].quat_wxyz.tolist() == pytest.approx([1, 0, 0, 0])
    assert not poses[0].flags & PoseFlag.MOTORS_ON
    e = np.array([[0.3, -0.2, 2.0], [-0.1, 0.4, -3.0]])
    q = euler_to_quat(e[:, 0], e[:, 1], e[:, 2])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert np.allclose(quat_to_euler(q), e)


def test_a_lifted_vehicle_pitches_forward_when_cflib_sends_positive_pitch(server):
    srv = server()
    with _connect(srv.uris()[0]) as scf:
        cmd = scf.cf.commander
        cmd.send_setpoint(0, 0, 0, 0)
        t_end = time.perf_counter() + 1.0
        while time.perf_counter() < t_end:
            cmd.send_setpoint(0.0, 8.0, 0.0, 50000)
            time.sleep(0.01)
        x = srv.sim.state[0].copy()
        cmd.send_setpoint(0, 0, 0, 0)
    assert x[2] > 0.05 and x[3] > 0.05  # airborne, moving toward +x
    assert math.degrees(x[7]) > 3.0


def test_several_vehicles_on_consecutive_ports(server):
    srv = server(n=2, start_m=(1.0, 1.0), spacing_m=0.5)
    assert srv.uris()[1].endswith(str(srv.port + 1))
    with _connect(srv.uris()[1]) as scf:
        scf.wait_for_params()
        assert scf.cf.param.get_value("sitl.vehicle") == "1"
    assert srv.sim.state[1, 1] == pytest.approx(1.5)


@pytest.mark.e2e
def test_sitl_cli_refuses_a_busy_port_in_one_line():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        if port + POSE_PORT_OFFSET > 65535:
            pytest.skip("port too high for a pose port")
        r = run_cli("sitl", "--port", str(port), "--duration-s", "1")
    assert "cannot listen" in cli_error_line(r, code=2)


def test_log_keeps_vehicle_0_over_the_last_window(tmp_path, monkeypatch):
    import agiletrack.hardware.sitl as sitl_mod
    monkeypatch.setattr(sitl_mod, "LOG_MAX_S", 0.05)  # 5 control periods
    srv = VirtualCrazyflies(2, port=free_port_block(2), log=True)
    try:
        for k in range(8):
            srv._step(k * 0.01)
        srv.write_log(tmp_path / "log.csv")
    finally:
        srv.close()
    lines = (tmp_path / "log.csv").read_text().splitlines()
    ticks = srv.config.ticks_per_control
    assert len(lines) == 1 + 5 * ticks  # header + the last 5 periods of one vehicle
    t0 = float(lines[1].split(",")[0])
    assert abs(t0 - (3 * ticks + 1) * srv.config.dt_s) < 1e-9  # times from the session start


# ------------------------------------------------------------------ hardening
def _rpyt(roll, pitch, yawrate, thrust) -> bytes:
    from agiletrack.hardware.sitl import PORT_COMMANDER, RPYT_STRUCT, _header
    return bytes([_header(PORT_COMMANDER, 0)]) + RPYT_STRUCT.pack(roll, pitch, yawrate, thrust)


def _udp(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.connect(("127.0.0.1", port))
    return s


def _settle_udp() -> None:
    time.sleep(0.02)  # loopback datagrams are in the socket's queue well within this


def test_non_finite_setpoints_never_reach_the_simulation():
    """A NaN roll froze the vehicle crashed, +-inf flipped it: the firmware (2026.08) has
    no check, so the sitl refuses such a packet, keeps the setpoint in force, logs it,
    and the simulation goes on finite."""
    srv = VirtualCrazyflies(1, port=free_port_block(1))
    v = srv.vehicles[0]
    a = _udp(srv.port)
    try:
        for pkt in (_rpyt(0, 0, 0, 0), _rpyt(2.0, 0, 0, 40000)):
            a.send(pkt)
        _settle_udp()
        srv._drain(v, 0.0, 0.0)
        assert v.commander.sp.tolist() == [2.0, 0.0, 0.0, 40000.0]
        for bad in (_rpyt(math.nan, 0, 0, 40000), _rpyt(0, math.inf, 0, 40000),
                    _rpyt(0, 0, -math.inf, 40000)):
            a.send(bad)
        _settle_udp()
        srv._drain(v, 0.05, 0.0)
        assert v.commander.sp.tolist() == [2.0, 0.0, 0.0, 40000.0] and v.nonfinite == 3
        assert sum("non-finite setpoint refused" in e["event"] for e in v.events) == 3
        for k in range(50):
            srv._step(0.05 + 0.01 * k)
        assert np.all(np.isfinite(srv.sim.state)) and srv.summary()["vehicles"][0][
            "nonfinite_setpoints"] == 3
    finally:
        a.close()
        srv.close()


def test_one_controlling_client_per_vehicle():
    from agiletrack.hardware.sitl import CLIENT_TIMEOUT_S
    srv = VirtualCrazyflies(1, port=free_port_block(1))
    v = srv.vehicles[0]
    a, b = _udp(srv.port), _udp(srv.port)
    try:
        a.send(_rpyt(0, 0, 0, 0))
        a.send(_rpyt(0, 0, 0, 40000))
        _settle_udp()
        srv._drain(v, 0.0, 0.0)
        b.send(_rpyt(0, 0, 0, 0))  # a second client tries to stop (or steer) it
        b.send(_rpyt(30.0, 0, 0, 60000))
        _settle_udp()
        srv._drain(v, 0.5, 0.0)
        assert v.commander.sp.tolist() == [0.0, 0.0, 0.0, 40000.0]
        assert sum("link: refused" in e["event"] for e in v.events) == 1  # logged once
        assert srv.summary()["vehicles"][0]["refused_packets"] == 2
        # the controller silent past the timeout: the other peer may take over
        b.send(_rpyt(0, 0, 0, 0))
        _settle_udp()
        srv._drain(v, 0.5 + CLIENT_TIMEOUT_S + 0.01, 0.0)
        assert v.client == b.getsockname() and v.commander.sp[3] == 0.0
        assert "controls now" in v.events[-1]["event"]
        # the controller's STOP (what fly sends last) frees the vehicle at once
        from agiletrack.hardware.sitl import GENERIC_TYPE_STOP, PORT_COMMANDER_GENERIC, _header
        b.send(bytes([_header(PORT_COMMANDER_GENERIC, 0), GENERIC_TYPE_STOP]))
        _settle_udp()
        srv._drain(v, 3.0, 0.0)
        a.send(_rpyt(0, 0, 0, 0))
        _settle_udp()
        srv._drain(v, 3.01, 0.0)
        assert v.client == a.getsockname()
    finally:
        a.close()
        b.close()
        srv.close()


def test_pose_subscriptions_are_capped_and_lapse_unless_renewed():
    """2000 four-byte requests from sockets that then closed made the sitl send 144 k
    datagrams/s for ever: now at most MAX_POSE_SUBSCRIBERS, each lapsing
    POSE_SUBSCRIPTION_S after its last request."""
    from agiletrack.hardware.sitl import MAX_POSE_SUBSCRIBERS, POSE_SUBSCRIPTION_S
    srv = VirtualCrazyflies(1, port=free_port_block(1))
    v = srv.vehicles[0]
    socks = [_udp(srv.port + POSE_PORT_OFFSET) for _ in range(40)]
    try:
        for s in socks:
            s.send(POSE_SUBSCRIBE)
        _settle_udp()
        srv._drain(v, 0.0, 0.0)
        assert len(v.subscribers) == MAX_POSE_SUBSCRIBERS
        # logged for the first few, counted for all
        assert sum("pose: refused a subscription" in e["event"] for e in v.events) == 10
        assert srv.summary()["vehicles"][0]["refused_pose_subscriptions"] == 32
        keep = next(s for s in socks if s.getsockname() in v.subscribers)
        for k in range(1, 7):  # one renews every second, the others never
            keep.send(POSE_SUBSCRIBE)
            _settle_udp()
            srv._drain(v, float(k), 0.0)
            srv._step(float(k))
        assert POSE_SUBSCRIPTION_S < 6.0 and list(v.subscribers) == [keep.getsockname()]
        srv._step(6.0 + POSE_SUBSCRIPTION_S + 0.01)
        assert v.subscribers == {}
    finally:
        for s in socks:
            s.close()
        srv.close()


def test_events_and_statistics_are_bounded(monkeypatch):
    from agiletrack.hardware import sitl
    monkeypatch.setattr(sitl, "EVENTS_MAX", 5)
    srv = VirtualCrazyflies(1, port=free_port_block(1))
    v = srv.vehicles[0]
    try:
        for k in range(20):
            srv._event(v, f"event {k}")
        assert len(v.events) == 5 and v.events_dropped == 15
        assert v.rtt_ms.maxlen == sitl.RTT_WINDOW
    finally:
        srv.close()


def test_a_host_that_is_not_loopback_is_warned_about():
    from agiletrack.hardware.sitl import is_loopback
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.10")
    r = run_cli("sitl", "--host", "0.0.0.0", "--port", str(free_port_block(1)),
                "--duration-s", "0.2")
    assert r.returncode == 0, r.stderr
    assert "--host 0.0.0.0 is not a loopback address" in r.stderr
    r = run_cli("sitl", "--port", str(free_port_block(1)), "--duration-s", "0.2")
    assert r.returncode == 0 and "warning" not in r.stderr


# cflib warns that the sitl's protocol 10 takes the legacy arming request (which it sends)
@pytest.mark.filterwarnings("ignore:The supervisor subsystem:UserWarning")
def test_the_brushless_needs_arming_before_any_thrust(server):
    """The brushless build's supervisor (CONFIG_MOTORS_REQUIRE_ARMING): thrust stays 0 until
    cflib's arming request, and again after the disarm; the cf21 needs none."""
    from agiletrack.core.params import CRAZYFLIE_BRUSHLESS
    from agiletrack.core.sim import SimConfig
    srv = server(config=SimConfig(params=CRAZYFLIE_BRUSHLESS))
    c = srv.vehicles[0].commander
    assert c.requires_arming and not c.armed
    with _connect(srv.uris()[0]) as scf:
        cmd = scf.cf.commander
        cmd.send_setpoint(0, 0, 0, 0)  # the thrust lock opens ...
        cmd.send_setpoint(0, 0, 0, 40000)
        time.sleep(0.05)
        assert c.sp[3] == 0.0  # ... but an unarmed vehicle gets no thrust
        scf.cf.supervisor.send_arming_request(True)
        time.sleep(0.05)
        cmd.send_setpoint(0, 0, 0, 40000)
        time.sleep(0.05)
        assert c.armed and c.sp[3] == 40000.0
        scf.cf.supervisor.send_arming_request(False)
        time.sleep(0.05)
        cmd.send_setpoint(0, 0, 0, 40000)
        time.sleep(0.05)
        assert not c.armed and c.sp[3] == 0.0
    plain = Commander("current")
    plain.on_arming(False)  # ignored: the cf21's firmware arms itself
    plain.on_rpyt(0, 0, 0, 0, 0.0)
    plain.on_rpyt(0, 0, 0, 40000, 0.01)
    assert not plain.requires_arming and plain.sp[3] == 40000.0
