"""The flight loop without sockets or real time: :class:`FlightLoop` stepped with
scripted poses, its clock (:class:`SlotClock`), and ``fly`` driving a fake link and
fake pose sources on a fake clock (scripted poses, or the simulator behind the
firmware's commander as the vehicle)."""

from __future__ import annotations

import dataclasses
import math
import re
import sys

import numpy as np
import pytest
from fly_fakes import DT_S, FakeClock, FakeLink, PoseStream, SimVehicle, pose

from agiletrack.control import make_controller
from agiletrack.core.errors import MissingExtraError
from agiletrack.core.params import CRAZYFLIE
from agiletrack.core.presets import CURRENT, THESIS
from agiletrack.core.setpoints import thrust_to_setpoint
from agiletrack.core.sim import SimConfig
from agiletrack.experiments.runner import run_batch
from agiletrack.hardware.fly import (
    BLIND_SETTLE_S,
    LAND_BELOW_M,
    PLL_STEP,
    STOP_S,
    UNLOCK_S,
    WINDOW_EARLY,
    WINDOW_LATE,
    CflibLink,
    FlightLog,
    FlightLoop,
    FlightOptions,
    FlyError,
    Geofence,
    MocapPoseSource,
    Mode,
    SafetyEnvelope,
    SlotClock,
    fly,
)
from agiletrack.hardware.protocol import PoseFlag, pack_pose, unpack_pose
from agiletrack.reference.trajectory import thesis_trajectory

SEED, STRETCH = 57, 1.3  # test_fly's short trajectory: 3.2 s, starts and ends at 1 m
TRAJ = thesis_trajectory(SEED).time_scaled(STRETCH)
START = TRAJ.evaluate(TRAJ.t_start_s, 0)[0]
GROUND = np.array([START[0], START[1], 0.0])  # straight below the start: no move leg
QUICK = FlightOptions(hold_s=0.5, transit_speed_m_s=1.0)
N_UNLOCK = round(UNLOCK_S / DT_S)
N_STOP = round(STOP_S / DT_S)
LEVEL = (0.0, 0.0, 0.0)
G = CRAZYFLIE.gravity_m_s2


class Flight:
    """A :class:`FlightLoop` stepped by hand: cycle ``k`` starts at ``(k + 1) dt``
    and its pose (if any) arrives just then."""

    def __init__(self, envelope=None, options=QUICK, start=GROUND, controller="lqi"):
        self.seq = 0
        self.loop = FlightLoop(TRAJ, controller, envelope, options,
                               first_pose=pose(0, 0.0, start), clock=lambda: 0.0)
        self.cycles: list = []
        self.pos = np.asarray(start, dtype=float)

    def step(self, pos=None, euler=LEVEL, stops=0, flags=PoseFlag.NONE, *, fresh=True):
        """One cycle with a pose at ``pos`` (default: where the vehicle is), or none."""
        now = (self.loop.k + 1) * DT_S
        sample = None
        if fresh:
            self.pos = self.pos if pos is None else np.asarray(pos, dtype=float)
            self.seq += 1
            sample = pose(self.seq, now, self.pos, euler, flags=flags)
        c = self.loop.step(sample, now, stops)
        self.cycles.append(c)
        return c

    def follow(self, until, limit=5000, **kw):
        """Cycles of a perfect vehicle (each pose where the previous cycle's reference
        put it) until ``until(cycle)``; returns that cycle."""
        for _ in range(limit):
            last = self.cycles[-1] if self.cycles else None
            pos = last.ref[0] if last is not None and last.ref is not None else None
            c = self.step(pos, **kw)
            if until(c):
                return c
        raise AssertionError("the condition never came")

    def to_leg(self, name):
        """Fly perfectly until the mission's leg ``name`` starts."""
        return self.follow(lambda c: c.mode == Mode.MISSION
                           and self.loop.legs[c.leg].name == name)

    @property
    def events(self) -> list[str]:
        return [e["event"] for e in self.loop.events]


def _sp(c) -> tuple:
    return (c.roll_deg, c.pitch_deg, c.yawrate_deg_s, c.thrust_pwm)


# ---------------------------------------------------------------- the wire and the modes
def test_pose_flags_keep_their_wire_values():
    assert [int(f) for f in (PoseFlag.MOTORS_ON, PoseFlag.WDT_LEVEL, PoseFlag.WDT_SHUTDOWN,
                             PoseFlag.THRUST_LOCKED, PoseFlag.CRASHED)] == [1, 2, 4, 8, 16]
    f = PoseFlag.MOTORS_ON | PoseFlag.CRASHED
    p = unpack_pose(pack_pose(0, f, 7, 0.5, [1, 2, 3], [1, 0, 0, 0]))
    assert p.flags == 17 and isinstance(p.flags, PoseFlag) and PoseFlag.CRASHED in p.flags


def test_fly_assumes_the_current_firmware_by_default():
    assert FlightOptions().firmware is CURRENT and QUICK.firmware is CURRENT
    assert FlightOptions(firmware="thesis").firmware is THESIS
    f = Flight()
    assert f.loop.firmware is CURRENT and f.loop.config.firmware is CURRENT
    assert f.loop.config.physics_hz == CURRENT.main_loop_hz
    assert all(leg.controller.firmware is CURRENT for leg in f.loop.legs)  # lqi designs for it
    with pytest.raises(ValueError, match="firmware"):
        FlightOptions(firmware="nosuch")


def test_modes_are_the_log_values():
    assert [int(m) for m in Mode] == [0, 1, 2, 3, 4]
    assert [m.label for m in Mode] == ["unlock", "mission", "descent", "blind-descent", "stop"]


# ---------------------------------------------------------------- FlightLoop.step
def test_unlock_sends_zero_thrust_then_takes_off():
    f = Flight()
    for k in range(N_UNLOCK):
        c = f.step()
        last = k == N_UNLOCK - 1
        assert _sp(c) == (0.0, 0.0, 0.0, 0) and c.ref is None
        assert (c.mode, c.leg) == ((Mode.MISSION, 0) if last else (Mode.UNLOCK, -1))
    assert f.events == ["unlocked; take-off"]
    assert f.loop.events[0]["t_s"] == pytest.approx((N_UNLOCK - 1) * DT_S)
    c = f.step()
    assert c.mode == Mode.MISSION and c.leg == 0 and c.thrust_pwm > 0
    assert c.ref[0] == pytest.approx(GROUND)  # the take-off leg starts where the vehicle is


def test_a_perfect_vehicle_flies_the_whole_mission():
    f = Flight()
    log = FlightLog(f.loop.n_max)
    while not f.loop.done:
        c = f.follow(lambda c: True)
        log.record(c, c.t_s, c.t_s)
    assert [leg.name for leg in f.loop.legs] == ["takeoff", "hold", "track", "land"]
    assert f.events == ["unlocked; take-off", "hold (lqi)", "track (lqi)", "land (lqi)",
                        "touch-down"]
    modes = [c.mode for c in f.cycles]
    assert modes[-N_STOP:] == [Mode.STOP] * N_STOP
    assert all(_sp(c) == (0.0, 0.0, 0.0, 0) for c in f.cycles[-N_STOP:])
    legs = [c.leg for c in f.cycles if c.mode == Mode.MISSION]
    assert legs == sorted(legs) and set(legs) == {0, 1, 2, 3}
    assert f.loop.succeeded and f.loop.safety_event is None and not f.loop.crashed
    f.loop.finish(link_lost=False)
    assert f.events[-1] == "motors stopped; mission complete"
    res = f.loop.result(log.as_dict(), setpoints_sent=len(f.cycles), missed_frames=0,
                        resyncs=0)
    assert res.completed and res.metrics["samples"] == res.metrics["samples_expected"]
    assert res.metrics["loop"]["cycles"] == len(f.cycles)
    assert list(res.log) == list(FlightLog.COLUMNS)


def test_a_pose_gap_starts_the_blind_descent_with_the_documented_timing():
    f = Flight()
    f.to_leg("hold")
    for _ in range(20):  # hover at the start, 1 m up, at rest
        f.step(START)
    lost_at = f.loop.last_recv_s
    while f.loop.mode == Mode.MISSION:
        c = f.step(fresh=False)
    age_ms = ((f.loop.k) * DT_S - lost_at) * 1e3  # the cycle's start less the last arrival
    assert 100.0 - 1e-9 < age_ms <= 110.0 + 1e-9  # the first cycle over the 0.1 s timeout
    assert c.mode == Mode.BLIND and f.loop.safety_event == "pose lost"
    m = re.fullmatch(r"no pose for (\d+) ms: blind descent, motors off in ([0-9.]+) s",
                     f.events[-1])
    assert m and int(m.group(1)) == round(age_ms)
    # hovering at 1 m: accelerate 0.3 s to -0.3 m/s, the rest at that speed, 2 s settle
    down_s = 0.3 + (1.0 - 0.5 * 0.3 * 0.3) / 0.3
    total_s = down_s + BLIND_SETTLE_S
    assert m.group(2) == f"{total_s:.1f}" == "5.5"
    force = f.loop.blind.force_n  # the recent hover force, within 0.8..1.25 m g
    assert force == f.loop.hover_force_n != CRAZYFLIE.weight_n
    assert 0.8 * CRAZYFLIE.weight_n <= force <= 1.25 * CRAZYFLIE.weight_n
    blind = [c]
    while f.loop.mode == Mode.BLIND:
        blind.append(f.step(fresh=False))
    assert len(blind) == round(total_s / DT_S) + 1  # the last one switches to STOP
    fw = QUICK.firmware  # fly's default, current: its thrust field
    down = round(float(thrust_to_setpoint(force * (G - 1.0) / G, CRAZYFLIE, fw)))
    settle = round(float(thrust_to_setpoint(force * (G - 0.5) / G, CRAZYFLIE, fw)))
    hover = round(float(thrust_to_setpoint(force, CRAZYFLIE, fw)))
    n_acc = math.ceil(0.3 / DT_S - 1e-9)
    n_down = math.ceil(down_s / DT_S - 1e-9)  # then the settle: as the start, downward
    assert [_sp(c) for c in blind[:n_acc]] == [(0.0, 0.0, 0.0, down)] * n_acc
    assert [_sp(c) for c in blind[n_acc + 1:n_down]] == [(0.0, 0.0, 0.0, hover)] * (
        n_down - n_acc - 1)
    assert [_sp(c) for c in blind[n_down + 1:-1]] == [(0.0, 0.0, 0.0, settle)] * (
        len(blind) - n_down - 2)
    assert f.events[-1] == "blind descent finished: motors off"
    assert _sp(blind[-1]) == (0.0, 0.0, 0.0, 0) and blind[-1].mode == Mode.STOP
    while not f.loop.done:
        assert f.step(fresh=False).thrust_pwm == 0
    f.loop.finish(link_lost=False)
    assert f.events[-1] == "motors stopped; mission ended (pose lost)"


def test_a_short_pose_gap_is_flown_through():
    f = Flight()
    f.to_leg("hold")
    for _ in range(5):
        assert f.step(fresh=False).mode == Mode.MISSION
    f.follow(lambda c: f.loop.legs[c.leg].name == "track")
    assert f.loop.safety_event is None and f.events[-1] == "track (lqi)"


def test_a_tilt_over_the_trip_stops_the_motors():
    f = Flight()
    f.step(euler=(math.radians(75), 0, 0))  # in unlock the vehicle may be anyhow
    assert f.loop.mode == Mode.UNLOCK and f.loop.safety_event is None
    f.to_leg("hold")
    c = f.step(euler=(math.radians(50), math.radians(60), 0))  # 71 deg of tilt
    assert c.mode == Mode.STOP and _sp(c) == (0.0, 0.0, 0.0, 0)
    assert f.events[-1] == "measured tilt 71 deg over 70 deg: motors off"
    assert f.loop.crashed and f.loop.safety_event == "tilt trip"
    for _ in range(N_STOP - 1):
        assert f.step().thrust_pwm == 0
    assert f.loop.done


def test_a_dry_run_never_trips_on_tilt_and_sends_no_thrust():
    f = Flight(options=FlightOptions(hold_s=0.5, transit_speed_m_s=1.0, dry_run=True))
    f.to_leg("hold")
    c = f.step(euler=(math.radians(80), 0, 0))
    assert c.mode == Mode.MISSION and c.thrust_pwm == 0 and f.loop.safety_event is None
    assert all(c.thrust_pwm == 0 for c in f.cycles)


def test_leaving_the_geofence_descends_once_and_lands():
    f = Flight()
    f.to_leg("track")
    out = np.array([4.5, START[1], 1.0])
    c = f.step(out)
    assert c.mode == Mode.DESCENT and f.loop.fence_breach and f.loop.safety_event == "geofence"
    assert f.events[-1] == (f"geofence crossed at (4.50, {START[1]:.2f}, 1.00) m: controlled "
                            f"descent from (4.50, {START[1]:.2f}, 1.00) m")
    assert c.ref[0] == pytest.approx(out)  # straight down from the measured position
    assert f.loop.descent.ref[-1, 0] == pytest.approx([4.5, START[1], -LAND_BELOW_M])
    n_events = len(f.events)
    c = f.follow(lambda c: c.mode != Mode.DESCENT)  # still outside: no second descent
    assert f.events[n_events:] == ["touch-down"] and c.mode == Mode.STOP
    assert not f.loop.completed and c.leg == -1


def test_a_descent_that_never_reaches_the_floor_times_out():
    f = Flight(envelope=SafetyEnvelope(descent_speed_m_s=0.5))  # the shortest leg allowed
    f.to_leg("track")
    f.step(stops=1)
    assert f.loop.mode == Mode.DESCENT
    n = f.loop.descent.n_cycles
    for _ in range(n - 1):  # the vehicle stays up
        assert f.step(stops=1).mode == Mode.DESCENT
    c = f.step(stops=1)
    assert c.mode == Mode.STOP and f.events[-1] == "descent timed out: motors off"


def test_stop_requests_descend_then_stop_the_motors():
    f = Flight()
    f.to_leg("hold")
    c = f.step(stops=1)
    assert c.mode == Mode.DESCENT and f.loop.safety_event == "stop requested"
    assert f.events[-1].startswith("stop requested (again: motors off): controlled descent "
                                   "from (")
    n_events = len(f.events)
    for _ in range(5):  # the same request is handled once
        assert f.step(stops=1).mode == Mode.DESCENT
    assert len(f.events) == n_events
    c = f.step(stops=2)
    assert c.mode == Mode.STOP and f.events[-1] == "stop requested: motors off"
    assert _sp(c) == (0.0, 0.0, 0.0, 0)


def test_a_stop_request_on_the_ground_stops_at_once():
    f = Flight()
    c = f.step(stops=1)
    assert c.mode == Mode.STOP and f.events == ["stop requested: motors off"]
    for _ in range(N_STOP - 1):
        f.step(stops=3)
    assert f.loop.done and len(f.events) == 1


def test_setpoints_are_clipped_to_the_envelope():
    env = SafetyEnvelope(max_tilt_deg=2.0, max_thrust_pwm=40000.0)
    wide = Flight()
    tight = Flight(envelope=env)
    for f in (wide, tight):
        f.to_leg("hold")
        f.step(START + np.array([1.0, -1.0, -0.5]))  # far from the reference: a big command
    c_wide, c_tight = wide.cycles[-1], tight.cycles[-1]
    assert abs(c_wide.roll_deg) > 2.0 and abs(c_wide.pitch_deg) > 2.0
    assert c_wide.thrust_pwm > 40000
    assert (c_tight.roll_deg, c_tight.pitch_deg) == (math.copysign(2.0, c_wide.roll_deg),
                                                      math.copysign(2.0, c_wide.pitch_deg))
    assert c_tight.thrust_pwm == 40000
    assert all(abs(c.roll_deg) <= 2.0 and abs(c.pitch_deg) <= 2.0 and c.thrust_pwm <= 40000
               for c in tight.cycles)


def test_a_non_finite_setpoint_stops_the_motors():
    f = Flight()
    f.to_leg("hold")
    f.loop.legs[f.loop.leg_i].controller = lambda state, ref: np.full((1, 4), np.nan)
    c = f.step()
    assert c.mode == Mode.STOP and _sp(c) == (0.0, 0.0, 0.0, 0)
    assert f.events[-1] == "non-finite setpoint: motors off"
    assert f.loop.safety_event == "non-finite setpoint"


def test_the_vehicle_crash_flag_marks_the_flight_crashed():
    f = Flight()
    f.step()
    assert not f.loop.crashed
    f.step(flags=PoseFlag.CRASHED | PoseFlag.MOTORS_ON)
    assert f.loop.crashed and f.cycles[-1].flags == 17


def test_the_first_safety_event_names_the_outcome():
    f = Flight()
    f.to_leg("hold")
    f.step(stops=1)
    f.step(np.array([4.5, 1.0, 1.0]))  # out of the fence while descending
    assert f.loop.safety_event == "stop requested"
    f.loop.link_lost("gone")
    assert f.loop.done and f.events[-1] == ("link lost (gone); the vehicle's watchdog levels it "
                                            "off after 0.5 s and stops its motors after 2 s")
    f.loop.finish(link_lost=True)
    assert f.events[-1] == "mission ended (link lost: the motors are the vehicle's watchdog's now)"
    assert f.loop.safety_event == "stop requested"


def test_bad_starts_are_refused():
    with pytest.raises(FlyError, match="is outside the geofence"):
        Flight(start=[5.0, 1.0, 0.0])
    fence = SafetyEnvelope(geofence=Geofence((0.0, 0.0, 0.0), (4.0, 4.0, 0.9)))
    with pytest.raises(FlyError, match="the takeoff leg would leave the geofence"):
        Flight(envelope=fence)


# ---------------------------------------------------------------- SlotClock
def test_slot_clock_windows_phase_lock_and_resync():
    s = SlotClock(10.0, DT_S)
    assert s.slot_s(0) == pytest.approx(10.0 + DT_S)
    assert s.window_open_s(s.slot_s(0)) == pytest.approx(10.0 + DT_S * (1 - WINDOW_EARLY))
    assert s.window_close_s(s.slot_s(0)) == pytest.approx(10.0 + DT_S * (1 + WINDOW_LATE))
    # poses arrive 3 ms after their slots: the grid moves half-way, at most 1 ms a cycle
    t0 = s.t0_s
    shifts = []
    for k in range(12):
        slot = s.slot_s(k)
        before = s.t0_s
        s.update(k, slot, t0 + k * DT_S + 0.003, slot)
        shifts.append(s.t0_s - before)
    assert shifts[:3] == pytest.approx([PLL_STEP * DT_S, PLL_STEP * DT_S, 0.0005])
    assert s.t0_s - t0 == pytest.approx(0.003, abs=1e-5) and s.missed == 0
    s.update(12, s.slot_s(12), None, s.slot_s(12) + WINDOW_LATE * DT_S)
    assert s.missed == 1 and s.resyncs == 0
    late = s.slot_s(13) + 0.05  # a stall: the cycle starts 5 periods late
    s.update(13, s.slot_s(13), None, late)
    assert s.resyncs == 1 and s.slot_s(13) == pytest.approx(late)


# ---------------------------------------------------------------- fly(), fake link and clock
def _ground_stream(clock, gaps=()):
    """Poses of a vehicle that stays on the ground; frame ``i`` in ``gaps`` never comes."""
    return PoseStream(clock, lambda i, t: None if i in gaps else (GROUND, LEVEL, PoseFlag.NONE),
                      phase_s=0.004)


def _fly(link, source, clock, options=QUICK, envelope=None, **kw):
    first = source.open()
    return fly(link, source, TRAJ, "lqi", envelope, options, first_pose=first,
               clock=clock, sleep=clock.sleep, **kw)


@pytest.mark.parametrize("firmware", [None, "thesis"])
def test_fly_with_the_simulator_as_the_vehicle_tracks_as_track_does(firmware):
    # None: fly's default (current) against a vehicle running it; else both run ``firmware``
    clock = FakeClock()
    v = SimVehicle(clock, GROUND, firmware=firmware)
    opts = QUICK if firmware is None else dataclasses.replace(QUICK, firmware=firmware)
    events = []
    res = _fly(v.link, v.source, clock, options=opts,
               on_event=lambda t, text: events.append(text))
    assert res.completed and res.safety_event is None
    assert res.metrics["firmware"] == v.config.firmware.name.value
    assert events == [e["event"] for e in res.events]
    assert events == ["unlocked; take-off", "hold (lqi)", "track (lqi)", "land (lqi)",
                      "touch-down", "motors stopped; mission complete"]
    doc = res.metrics
    assert doc["samples"] == doc["samples_expected"] and not doc["crashed"]
    assert doc["setpoints_sent"] == v.link.sent == doc["loop"]["cycles"]
    lp = doc["loop"]
    assert lp["missed_frames"] == 0 and lp["resyncs"] == 0
    assert lp["period_ms"]["median"] == pytest.approx(10.0)
    assert lp["pose_to_setpoint_ms"]["max"] == pytest.approx(0.0)  # the fake clock stands still
    assert bool(np.all(res.log["fresh"]))
    assert v.position_m[2] < 0.01 and not v.crashed and v.commander.sp[3] == 0.0
    track = run_batch(make_controller("lqi"), [TRAJ], SimConfig(firmware=v.config.firmware))
    assert doc["rms"]["pos_cm"] <= 1.5 * track.run_metrics(0)["rms"]["pos_cm"]


def test_fly_lands_blind_after_the_pose_stream_stops():
    clock = FakeClock()
    v = SimVehicle(clock, GROUND, fault=lambda since, p, e: None if since is not None
                   and since >= 2.0 else (p, e))
    res = _fly(v.link, v.source, clock)
    assert not res.completed and res.safety_event == "pose lost"
    texts = [e["event"] for e in res.events]
    m = next(re.fullmatch(r"no pose for \d+ ms: blind descent"
                          r"(?:, braking [0-9.]+ m/s for [0-9.]+ s)?, motors off in ([0-9.]+) s", t)
             for t in texts if "blind descent," in t)
    assert m and float(m.group(1)) <= 8.2
    assert texts[-2:] == ["blind descent finished: motors off",
                          "motors stopped; mission ended (pose lost)"]
    assert v.position_m[2] < 0.01 and not v.crashed  # a soft landing, without a pose
    modes = res.log["mode"]
    n_blind = int(np.sum(modes == Mode.BLIND))  # then one cycle switches to STOP
    assert abs(n_blind * DT_S - float(m.group(1))) <= 0.05 + DT_S / 2  # as announced
    assert np.all(res.log["setpoint"][modes == Mode.BLIND][:, 0:3] == 0.0)


def test_fly_ends_when_the_link_is_lost():
    clock = FakeClock()
    link = FakeLink(lose_after=50)
    res = _fly(link, _ground_stream(clock), clock)
    assert link.sent == 50 and res.metrics["loop"]["cycles"] == 50
    assert res.safety_event == "link lost" and not res.completed
    assert [e["event"] for e in res.events][-2:] == [
        "link lost (fake radio gone); the vehicle's watchdog levels it off after 0.5 s and "
        "stops its motors after 2 s",
        "mission ended (link lost: the motors are the vehicle's watchdog's now)"]


def test_fly_counts_missed_frames_and_re_anchors_after_a_stall():
    clock = FakeClock()
    link = FakeLink(lose_after=200)
    res = _fly(link, _ground_stream(clock, gaps={40, 41, 42}), clock)
    assert res.metrics["loop"]["missed_frames"] == 3 and res.metrics["loop"]["resyncs"] == 0
    assert int(np.sum(~res.log["fresh"])) == 3
    clock = FakeClock()
    link = FakeLink(lose_after=200, on_send=lambda n: clock.sleep(0.05) if n == 100 else None)
    res = _fly(link, _ground_stream(clock), clock)
    lp = res.metrics["loop"]
    assert lp["resyncs"] == 1 and lp["missed_frames"] == 0
    assert lp["period_ms"]["max"] == pytest.approx(50.0)  # the stalled cycle
    assert lp["period_ms"]["median"] == pytest.approx(10.0)


def test_fly_dry_run_sends_setpoints_without_thrust():
    clock = FakeClock()
    link = FakeLink(lose_after=300)
    opts = FlightOptions(hold_s=0.5, transit_speed_m_s=1.0, dry_run=True)
    res = _fly(link, _ground_stream(clock), clock, options=opts)
    assert res.metrics["dry_run"] and link.sent == 300
    assert all(sp[3] == 0 for sp in link.setpoints)
    assert np.all(res.log["setpoint"][:, 3] == 0)


def test_fly_needs_a_fresh_pose_after_the_set_up():
    clock = FakeClock()
    link = FakeLink()
    stream = PoseStream(clock, lambda i, t: (GROUND, LEVEL, PoseFlag.NONE) if i == 0 else None)
    with pytest.raises(FlyError, match="no pose from the fake pose stream after the set-up"):
        _fly(link, stream, clock)
    assert link.sent == 0


# ---------------------------------------------------------------- optional dependencies
def test_a_missing_cflib_names_the_fly_extra(monkeypatch):
    for name in ("cflib", "cflib.crtp", "cflib.crazyflie"):
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(MissingExtraError, match=r"agiletrack\[fly\]"):
        CflibLink("udp://127.0.0.1:1").open(0.1)


def test_a_missing_motioncapture_names_the_fly_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "motioncapture", None)
    with pytest.raises(MissingExtraError, match=r"agiletrack\[fly\]"):
        MocapPoseSource("vicon", "127.0.0.1", "cf").open(0.1)


@pytest.mark.parametrize("seed, t_loss_s", [(15, 5.2), (3, 6.52), (7, 6.16)])
def test_a_pose_loss_at_speed_brakes_and_lands_inside_the_fence(seed, t_loss_s):
    """Lost at up to 2.5 m/s in a fast thesis trajectory (fly's default mission, the
    simulator behind the firmware's commander as the vehicle): the blind descent brakes,
    levels and comes down inside the fence, slower than the crash speed (the simulator
    marks a faster touch-down crashed).  Before the brake, all three coasted out of the
    fence and two crashed (40 moments of 4 trajectories: 6 inside, 33 crashed)."""
    from agiletrack.core.sim import ExitStatus
    traj = thesis_trajectory(seed)
    start = traj.evaluate(traj.t_start_s, 0)[0]
    clock = FakeClock()
    v = SimVehicle(clock, [start[0], start[1], 0.0],
                   fault=lambda since, p, e: None if since is not None and since >= t_loss_s
                   else (p, e))
    res = fly(v.link, v.source, traj, "lqi", None, FlightOptions(), first_pose=v.source.open(),
              clock=clock, sleep=clock.sleep)
    assert res.safety_event == "pose lost" and not res.completed
    assert any("braking" in e["event"] for e in res.events)
    for _ in range(1000):  # motors off: on until it rests on the floor
        v.sim.step(np.zeros((1, 4)))
    x = v.sim.state[0]
    assert v.sim.status[0] == ExitStatus.FLYING and x[2] < 0.01  # landed, not crashed
    fence = SafetyEnvelope().geofence
    assert fence.lo_m[0] <= x[0] <= fence.hi_m[0] and fence.lo_m[1] <= x[1] <= fence.hi_m[1]


def test_the_envelope_is_bounded_to_what_a_crazyflie_survives():
    for kw, msg in [({"max_tilt_deg": 1000}, "--max-tilt-deg: at most 60"),
                    ({"descent_speed_m_s": 1e6}, "--descent-speed-m-s: at most 0.5"),
                    ({"pose_timeout_s": 1e9}, "--pose-timeout-s: at most 0.5"),
                    ({"max_yawrate_deg_s": 1e4}, "--max-yawrate-deg-s: at most 400"),
                    ({"trip_tilt_deg": 40.0}, "--trip-tilt-deg: must exceed --max-tilt-deg"),
                    ({"max_tilt_deg": float("nan")}, "must be a positive number")]:
        with pytest.raises(FlyError, match=re.escape(msg)):
            SafetyEnvelope(**kw)


def test_the_yaw_rate_is_clipped_and_a_crash_flag_ends_the_mission():
    f = Flight(envelope=SafetyEnvelope(max_yawrate_deg_s=150.0))
    sp = f.loop._limit(np.array([10.0, -70.0, -900.0, 70000.0]), 0.0)
    assert sp.tolist() == [10.0, -45.0, -150.0, 60000.0]
    f.to_leg("hold")
    c = f.step(flags=PoseFlag.CRASHED | PoseFlag.MOTORS_ON)
    assert c.mode == Mode.STOP and f.loop.crashed and f.loop.safety_event == "crashed"
    assert f.events[-1] == "the vehicle reports a crash: motors off"
    while not f.loop.done:
        f.step()
    f.loop.finish(link_lost=False)
    assert not f.loop.succeeded and f.events[-1] == "motors stopped; mission ended (crashed)"


def test_the_blind_brake_opposes_the_velocity_at_the_measured_yaw():
    """Against +x at yaw 0: pitch back (negative), no roll; against +y at yaw 0.3 rad: the
    roll and pitch that give -y in the world (f_p); commanded for |v| / a, level after."""
    from agiletrack.control.flatness import f_p
    from agiletrack.core.state import N_STATE, PSI, VX, VY
    from agiletrack.hardware.fly import BLIND_BRAKE_TILT_DEG, BlindDescent
    env = SafetyEnvelope()
    a_brake = G * math.tan(math.radians(BLIND_BRAKE_TILT_DEG))
    for vel, psi in (((2.0, 0.0), 0.0), ((0.0, 2.0), 0.3)):
        x = np.zeros(N_STATE)
        x[2], x[VX], x[VY], x[PSI] = 1.0, vel[0], vel[1], psi
        b = BlindDescent.plan(0, x, 0.0, CRAZYFLIE.weight_n, DT_S, envelope=env)
        assert b.brake_s == pytest.approx(2.0 / a_brake)
        phi, theta = np.radians(b.setpoints[0, 0]), np.radians(b.setpoints[0, 1])
        acc = f_p(1.0, phi, theta, psi, 1.0)  # the thrust's direction
        want = -np.asarray(vel) / 2.0  # against the velocity ...
        assert acc[:2] / np.linalg.norm(acc[:2]) == pytest.approx(want, abs=1e-9)
        tilt = math.degrees(math.acos(math.cos(phi) * math.cos(theta)))
        assert tilt == pytest.approx(BLIND_BRAKE_TILT_DEG)  # ... at the brake's tilt
        assert np.all(b.setpoints[math.ceil(b.brake_s / DT_S) + 1:, :3] == 0.0)


def test_a_blind_descent_falling_fast_slows_at_once_even_while_braking():
    from agiletrack.core.state import N_STATE, VX, VZ
    from agiletrack.hardware.fly import BlindDescent
    x = np.zeros(N_STATE)
    x[2], x[VX], x[VZ] = 0.5, 2.0, -1.0  # falling at 1 m/s, 0.5 m up, moving fast
    b = BlindDescent.plan(0, x, 0.0, CRAZYFLIE.weight_n, DT_S, envelope=SafetyEnvelope())
    assert b.brake_s > 0 and b.az_m_s2 > 0
    # from the first cycle the vertical force exceeds the hover force (the fall is slowed)
    thrust = b.setpoints[0, 3]
    level_hover = thrust_to_setpoint(CRAZYFLIE.weight_n, CRAZYFLIE, CURRENT)
    assert thrust > level_hover


def test_a_yaw_spline_s_mission_holds_its_first_yaw_before_it_and_its_last_after():
    from agiletrack.hardware.fly import plan_mission
    from agiletrack.reference.spline import Trajectory
    tr = thesis_trajectory(0)
    turning = Trajectory(tr.knots_s, tr.control_points_m,
                         yaw_control_points_rad=np.linspace(0.4, 1.9, tr.n_control_points))
    start = tr.evaluate(tr.t_start_s)[0]
    ground = (start[0] + 0.5, start[1], 0.0)  # a move leg too
    legs = plan_mission(ground, turning, "lqi", FlightOptions(firmware="current"),
                        SimConfig(firmware=CURRENT))
    assert [leg.name for leg in legs] == ["takeoff", "move", "hold", "track", "land"]
    for leg in legs[:3]:
        assert not leg.traj.turns and leg.traj.yaw_rad == 0.4, leg.name
    assert legs[3].traj is turning
    assert not legs[4].traj.turns and abs(legs[4].traj.yaw_rad - 1.9) < 1e-12
