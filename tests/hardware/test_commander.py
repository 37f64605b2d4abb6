"""The virtual Crazyflie's commander per firmware preset, driven directly on synthetic
times: thrust lock, thrust rules, setpoint watchdog, current's lock until restart; one
check through the sitl's packet handler and its control period."""

from __future__ import annotations

import numpy as np
import pytest
from sitl_helpers import free_port

from agiletrack.core.presets import CURRENT, LEGACY_2015, PRESET_NAMES, THESIS, firmware_preset
from agiletrack.core.sim import SimConfig
from agiletrack.hardware.sitl import (
    IS_FLYING_HYSTERESIS_S,
    PORT_COMMANDER,
    PORT_COMMANDER_GENERIC,
    RPYT_STRUCT,
    Commander,
    PoseFlag,
    VirtualCrazyflies,
    _header,
    commander_thrust_rules,
    handle_crtp,
)

HOVERING = 45000  # a thrust field with the motors on under every preset


def _flying(firmware, t0_s: float = 0.0) -> Commander:
    """A commander unlocked at ``t0_s`` that receives (10, -4, 20, HOVERING) 0.1 s later,
    the motors on from then (``in_force`` called as the sitl calls it)."""
    c = Commander(firmware)
    c.on_rpyt(0, 0, 0, 0, t0_s)
    c.on_rpyt(10.0, -4.0, 20.0, HOVERING, t0_s + 0.1)
    assert c.in_force(t0_s + 0.1)[0][3] == HOVERING
    return c


# ---------------------------------------------------------------- the watchdog's times
@pytest.mark.parametrize("name", PRESET_NAMES)
def test_watchdog_levels_off_after_0_5_s_and_stops_after_2_s(name):
    preset = firmware_preset(name)
    c = _flying(name)
    assert (c.level_off_after_s, c.shutdown_after_s) == (0.5, 2.0)
    assert (c.level_off_after_s, c.shutdown_after_s) == (preset.level_off_after_s,
                                                         preset.shutdown_after_s)
    t = 0.1  # the last setpoint
    sp, flags = c.in_force(t + 0.5 - 0.001)
    assert flags == PoseFlag.NONE and sp.tolist() == [10.0, 4.0, 20.0, HOVERING]
    sp, flags = c.in_force(t + 0.5 + 0.001)
    assert flags == PoseFlag.WDT_LEVEL and sp.tolist() == [0.0, 0.0, 0.0, HOVERING]  # level
    sp, flags = c.in_force(t + 2.0 - 0.001)
    assert flags == PoseFlag.WDT_LEVEL and sp.tolist() == [0.0, 0.0, 0.0, HOVERING]
    sp, flags = c.in_force(t + 2.0 + 0.001)
    assert flags == PoseFlag.WDT_SHUTDOWN and sp.tolist() == [0.0] * 4  # motors off


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_the_watchdog_times_are_the_preset_s(name):
    import dataclasses
    preset = dataclasses.replace(firmware_preset(name), level_off_after_s=0.2,
                                 shutdown_after_s=0.7)
    c = _flying(preset)
    assert c.in_force(0.1 + 0.19)[1] == PoseFlag.NONE
    assert c.in_force(0.1 + 0.21)[1] == PoseFlag.WDT_LEVEL
    assert c.in_force(0.1 + 0.69)[1] == PoseFlag.WDT_LEVEL
    sp, flags = c.in_force(0.1 + 0.71)
    assert flags == PoseFlag.WDT_SHUTDOWN and not np.any(sp)


def test_a_fresh_setpoint_ends_the_level_off():
    for name in PRESET_NAMES:
        c = _flying(name)
        assert c.in_force(1.0)[1] == PoseFlag.WDT_LEVEL
        c.on_rpyt(1.0, 2.0, 3.0, 30000, 1.0)
        sp, flags = c.in_force(1.01)
        assert flags == PoseFlag.NONE, name
        # legacy and current keep the thrust lock open through a level-off ...
        expect = 0.0 if name == "thesis" else 30000.0  # ... thesis re-locks it
        assert sp.tolist() == [1.0, -2.0, 3.0, expect], name


# ---------------------------------------------------------------- after the shutdown
def test_current_locks_until_restart_after_the_shutdown():
    c = _flying("current")
    assert c.lock_until_reboot and CURRENT.lock_until_reboot
    t_off = 0.1 + CURRENT.shutdown_after_s + 0.01
    c.in_force(0.1 + CURRENT.level_off_after_s + 0.01)  # the level-off, motors still on
    sp, flags = c.in_force(t_off)
    assert c.locked_until_restart and c.thrust_locked
    assert flags == PoseFlag.WDT_SHUTDOWN and not np.any(sp)
    applied = c.max_thrust_applied
    c.on_rpyt(0, 0, 0, 0, t_off + 0.1)  # a zero-thrust packet does not unlock ...
    assert c.locked_until_restart and c.thrust_locked
    for k in range(50):  # ... nor a stream of setpoints
        c.on_rpyt(1.0, 0.0, 0.0, HOVERING, t_off + 0.2 + 0.01 * k)
        sp, flags = c.in_force(t_off + 0.2 + 0.01 * k)
        assert flags == PoseFlag.WDT_SHUTDOWN and not np.any(sp)
    assert c.max_thrust_received == HOVERING and c.max_thrust_applied == applied
    assert c.n_setpoints == 2 + 1 + 50
    c = Commander("current")  # a restart: a fresh commander, locked until a zero thrust
    c.on_rpyt(0, 0, 0, 0, 10.0)
    c.on_rpyt(0, 0, 0, HOVERING, 10.01)
    assert c.in_force(10.01)[0][3] == HOVERING and not c.locked_until_restart


def test_current_does_not_lock_a_vehicle_that_was_not_flying():
    # supervisor: only Flying / WarningLevelOut go to Locked on the watchdog's timeout
    c = Commander("current")
    for k in range(30):  # zero-thrust setpoints only: the motors never ran
        c.on_rpyt(0, 0, 0, 0, 0.01 * k)
        c.in_force(0.01 * k)
    assert c.in_force(0.29 + 2.01)[1] == PoseFlag.WDT_SHUTDOWN
    assert not c.locked_until_restart
    c.on_rpyt(0, 0, 0, HOVERING, 3.0)  # the lock stays open: thrust flows at once
    assert c.in_force(3.0)[0][3] == HOVERING
    # landed: zero thrust streamed for longer than the hysteresis, then silence
    c = _flying("current")
    t = 0.2
    while t < 0.2 + IS_FLYING_HYSTERESIS_S:
        c.on_rpyt(0, 0, 0, 0, t)
        c.in_force(t)
        t += 0.01
    c.in_force(t + 3.0)
    assert not c.locked_until_restart


def test_current_locks_a_vehicle_that_stopped_its_motors_just_before_the_silence():
    # the motors stopped 0.1 s before the last setpoint: still "flying" when the
    # level-off began (within the 2 s hysteresis), so the timeout locks it
    c = _flying("current")
    for k in range(10):
        c.on_rpyt(0, 0, 0, 0, 0.2 + 0.01 * k)
        c.in_force(0.2 + 0.01 * k)
    c.in_force(0.29 + 0.6)
    c.in_force(0.29 + 2.01)
    assert c.locked_until_restart


def test_legacy_relocks_after_the_shutdown_and_a_zero_thrust_unlocks_it():
    c = _flying("legacy-2015")
    assert not c.lock_until_reboot and not LEGACY_2015.lock_until_reboot
    t_off = 0.1 + LEGACY_2015.shutdown_after_s + 0.01
    sp, flags = c.in_force(t_off)
    assert flags == PoseFlag.WDT_SHUTDOWN and not np.any(sp) and c.thrust_locked
    c.on_rpyt(0, 0, 0, HOVERING, t_off + 0.1)  # locked: thrust stays 0
    assert c.in_force(t_off + 0.1)[0][3] == 0.0 and c.thrust_locked
    c.on_rpyt(0, 0, 0, 0, t_off + 0.2)  # a zero-thrust packet unlocks (no reboot)
    assert not c.thrust_locked
    c.on_rpyt(0, 0, 0, HOVERING, t_off + 0.3)
    assert c.in_force(t_off + 0.3)[0][3] == HOVERING
    assert not c.locked_until_restart


def test_thesis_keeps_today_s_relock_on_the_next_packet():
    c = _flying("thesis")
    assert not THESIS.lock_until_reboot
    c.in_force(0.1 + 2.01)
    c.on_rpyt(0, 0, 0, HOVERING, 3.0)
    assert c.in_force(3.0)[0][3] == 0.0 and c.thrust_locked
    c.on_rpyt(0, 0, 0, 0, 3.01)
    c.on_rpyt(0, 0, 0, HOVERING, 3.02)
    assert c.in_force(3.02)[0][3] == HOVERING and not c.locked_until_restart


# ---------------------------------------------------------------- the thrust rules
@pytest.mark.parametrize("name, at_1000", [("legacy-2015", 0.0), ("current", 1000.0),
                                           ("thesis", 1000.0)])
def test_thrust_rules_at_1000_and_the_60000_clamp(name, at_1000):
    c = Commander(name)
    c.on_rpyt(0, 0, 0, 0, 0.0)
    for thrust, expect in ((1, 0.0), (999, 0.0), (1000, at_1000), (1001, 1001.0),
                           (59999, 59999.0), (60000, 60000.0), (60001, 60000.0),
                           (65535, 60000.0)):
        c.on_rpyt(0, 0, 0, thrust, 0.01)
        assert c.in_force(0.01)[0][3] == expect, (name, thrust)
    assert c.max_thrust_received == 65535 and c.max_thrust_applied == 60000.0


def test_thrust_rules_are_the_preset_s():
    # legacy: thrust <= 1000 is 0 (commander.c:192-199); current: thrust < 1000 is 0
    assert commander_thrust_rules(LEGACY_2015) == (1000, 60000)
    assert commander_thrust_rules(CURRENT) == (999, 60000)
    # thesis: no commander in the model (0, 65535); the sitl puts current's in front
    assert (THESIS.thrust_off_max_raw, THESIS.thrust_max_raw) == (0, 65535)
    assert commander_thrust_rules(THESIS) == (999, 60000)
    import dataclasses
    c = Commander(dataclasses.replace(LEGACY_2015, thrust_off_max_raw=5000, thrust_max_raw=50000))
    c.on_rpyt(0, 0, 0, 0, 0.0)
    for thrust, expect in ((5000, 0.0), (5001, 5001.0), (50001, 50000.0)):
        c.on_rpyt(0, 0, 0, thrust, 0.01)
        assert c.in_force(0.01)[0][3] == expect


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_thrust_is_locked_until_a_zero_thrust_setpoint(name):
    c = Commander(name)
    c.on_rpyt(1.0, 0.0, 0.0, 40000, 0.0)
    assert c.thrust_locked and c.in_force(0.0)[0].tolist() == [1.0, 0.0, 0.0, 0.0]
    assert c.max_thrust_received == 40000 and c.max_thrust_applied == 0.0
    c.on_rpyt(0, 0, 0, 0, 0.01)
    c.on_rpyt(0, 0, 0, 40000, 0.02)
    assert not c.thrust_locked and c.in_force(0.02)[0][3] == 40000.0
    assert c.max_thrust_applied == 40000.0


# ---------------------------------------------------------------- commander-generic packets
def test_stop_and_notify_stop_per_preset():
    # legacy-2015 has no commander-generic port: both are dropped
    c = _flying("legacy-2015")
    c.on_stop(0.2)
    c.on_notify_stop(100, 0.2)
    assert c.in_force(0.2)[0][3] == HOVERING and c.t_last_s == 0.1
    # current: STOP is the zero setpoint and feeds the watchdog; notify-stop changes nothing
    c = _flying("current")
    c.on_notify_stop(100, 0.2)
    assert c.t_last_s == 0.1 and c.in_force(0.2)[0][3] == HOVERING
    c.on_stop(0.3)
    assert c.t_last_s == 0.3 and not np.any(c.in_force(0.3)[0])
    # thesis: notify-stop moves the shutdown to remain_valid_ms later (today's)
    c = _flying("thesis")
    c.on_notify_stop(100, 0.2)
    assert c.in_force(0.29)[0][3] == HOVERING and c.in_force(0.31)[1] == PoseFlag.WDT_SHUTDOWN


# ---------------------------------------------------------------- through the sitl
def _rpyt(thrust: int, roll_deg: float = 0.0) -> bytes:
    return bytes([_header(PORT_COMMANDER, 0)]) + RPYT_STRUCT.pack(roll_deg, 0.0, 0.0, thrust)


def test_sitl_current_flies_then_locks_until_restart_and_says_so():
    events = []
    srv = VirtualCrazyflies(1, port=free_port(), config=SimConfig(firmware="current"),
                            on_event=lambda i, t, text: events.append(text))
    try:
        v = srv.vehicles[0]
        assert v.commander.firmware is CURRENT and srv.sim.config.physics_hz == 1000
        hover = round(srv.sim.hover_setpoint * 1.1)  # climbs
        t = 0.0
        handle_crtp(v, _rpyt(0), t)
        for _ in range(50):
            t += 0.01
            handle_crtp(v, _rpyt(hover), t)
            srv._step(t)
        assert srv.sim.state[0, 2] > 0.02 and PoseFlag.MOTORS_ON in v.last_flags
        t_last = t
        while t < t_last + 2.05:  # silence: level off, then stop and lock
            t += 0.01
            srv._step(t)
        assert v.commander.locked_until_restart
        assert v.last_flags & (PoseFlag.WDT_SHUTDOWN | PoseFlag.THRUST_LOCKED) == (
            PoseFlag.WDT_SHUTDOWN | PoseFlag.THRUST_LOCKED)
        handle_crtp(v, _rpyt(0), t)  # a zero-thrust packet, then thrust: motors stay off
        for _ in range(10):
            t += 0.01
            handle_crtp(v, _rpyt(hover), t)
            srv._step(t)
        assert PoseFlag.MOTORS_ON not in v.last_flags
        handle_crtp(v, bytes([_header(PORT_COMMANDER_GENERIC, 0), 0]), t)  # STOP: no unlock
        assert v.commander.locked_until_restart
        s = srv.summary()
    finally:
        srv.close()
    assert s["firmware"] == "current" and s["vehicles"][0]["locked_until_restart"]
    assert s["vehicles"][0]["max_thrust_received"] == hover
    assert events[:2] == ["thrust unlocked", f"first thrust ({hover})"]
    assert "watchdog: no setpoint for 0.5 s, levelling off" in events
    assert "watchdog: no setpoint for 2 s, motors stopped" in events
    assert sum("locked until restart" in e for e in events) == 1
