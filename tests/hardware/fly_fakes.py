"""Fakes for the flight loop's unit tests: a clock the test advances, a link that
records setpoints, and pose sources on that clock (scripted poses, or the simulator
as the vehicle behind the firmware's commander), so that ``fly`` runs without
sockets or real time."""

from __future__ import annotations

import threading

import numpy as np

from agiletrack.core.sim import ExitStatus, SimConfig, Simulator
from agiletrack.core.state import ATT, POS
from agiletrack.hardware.fly import FlightOptions, PoseSample
from agiletrack.hardware.protocol import PoseFlag, euler_to_quat
from agiletrack.hardware.sitl import PREROLL_S, Commander

DT_S = SimConfig().control_dt_s


class FakeClock:
    """Seconds that pass only when the test (or a fake waiting) says so."""

    def __init__(self, t0_s: float = 1000.0):
        self.now = t0_s

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.now += max(s, 0.0)


class FakeLink:
    """Records every setpoint; ``lose_after`` sends, the link reports a loss;
    ``on_send(n)`` runs after send number ``n`` (from 1)."""

    def __init__(self, lose_after: int | None = None, on_send=None):
        self.lost = threading.Event()
        self.lost_reason = ""
        self.sent = 0
        self.setpoints: list[tuple] = []
        self.lose_after = lose_after
        self.on_send = on_send

    def send(self, roll_deg, pitch_deg, yawrate_deg_s, thrust_pwm) -> None:
        self.setpoints.append((roll_deg, pitch_deg, yawrate_deg_s, thrust_pwm))
        self.sent += 1
        if self.on_send is not None:
            self.on_send(self.sent)
        if self.lose_after is not None and self.sent >= self.lose_after:
            self.lost_reason = "fake radio gone"
            self.lost.set()


def pose(seq: int, t_s: float, pos_m, euler_rad=(0.0, 0.0, 0.0), recv_s: float | None = None,
         flags: PoseFlag = PoseFlag.NONE) -> PoseSample:
    q = euler_to_quat(*(np.array([a]) for a in euler_rad))[0]
    return PoseSample(seq, t_s, np.asarray(pos_m, dtype=float), q,
                      t_s if recv_s is None else recv_s, flags)


class PoseStream:
    """A pose every ``period_s`` on ``clock`` (the ``i``-th at ``t0 + i period``), each
    from ``make(i, t_s)`` -> ``(pos_m, euler_rad, flags)``, or ``None`` for a frame
    that never comes.  ``wait`` waits on the fake clock as a real source waits."""

    name = "the fake pose stream"

    def __init__(self, clock: FakeClock, make, period_s: float = DT_S, phase_s: float = 0.0):
        self.clock = clock
        self.make = make
        self.period_s = period_s
        self.t0_s = clock.now + phase_s
        self.i = 0
        self.seq = 0
        self.latest: PoseSample | None = None

    def _next_s(self) -> float:
        return self.t0_s + self.i * self.period_s

    def _advance(self, until_s: float) -> None:
        while self._next_s() <= until_s:
            t = self._next_s()
            p = self.make(self.i, t)
            self.i += 1
            if p is not None:
                pos, euler, flags = p
                self.seq += 1
                self.latest = pose(self.seq, t, pos, euler, recv_s=t, flags=flags)

    def open(self, timeout_s: float = 1.0) -> PoseSample:
        first = self.wait(0, self.clock.now + timeout_s)
        assert first is not None
        return first

    def wait(self, after_seq: int, until_s: float) -> PoseSample | None:
        self._advance(self.clock.now)
        while True:
            if self.latest is not None and self.latest.seq > after_seq:
                return self.latest
            if self._next_s() > until_s:
                self.clock.now = max(self.clock.now, until_s)
                return None
            self.clock.now = max(self.clock.now, self._next_s())
            self._advance(self.clock.now)

    def close(self) -> None:
        pass


class SimVehicle:
    """The simulator as the vehicle: :attr:`link` takes the setpoints into the
    firmware's commander (thrust lock, limits, watchdog: ``sitl.Commander``, pitch
    negated on the wire as cflib sends it), :attr:`source` streams its pose, one
    physics period per pose.  ``fault(t_s, pos_m, euler_rad)`` (time since the
    first thrust, or ``None`` before it) may return ``None`` (the frame is lost) or
    a changed ``(pos_m, euler_rad)``.  The vehicle runs ``firmware`` (default: what
    ``fly`` assumes, ``FlightOptions().firmware``): its simulator and its commander."""

    def __init__(self, clock: FakeClock, start_m, *, fault=None, phase_s: float = 0.003,
                 link: FakeLink | None = None, firmware=None):
        self.clock = clock
        self.config = SimConfig(firmware=FlightOptions().firmware if firmware is None
                                else firmware)
        self.sim = Simulator(1, self.config)
        self.sim.reset(np.asarray(start_m, dtype=float)[None, :])
        for _ in range(round(PREROLL_S * self.config.control_hz)):
            self.sim.step(np.zeros((1, 4)))
        self.commander = Commander(self.config.firmware)
        self.fault = fault
        self.t_first_thrust_s: float | None = None
        self.link = link if link is not None else FakeLink()
        inner_send = self.link.send

        def send(roll_deg, pitch_deg, yawrate_deg_s, thrust_pwm):
            self.commander.on_rpyt(roll_deg, -pitch_deg, yawrate_deg_s, int(thrust_pwm),
                                   self.clock.now)
            inner_send(roll_deg, pitch_deg, yawrate_deg_s, thrust_pwm)

        self.link.send = send
        self.source = PoseStream(clock, self._pose, phase_s=phase_s)

    def _pose(self, i: int, t_s: float):
        sp, flags = self.commander.in_force(t_s)
        self.sim.step(sp[None, :])
        x = self.sim.state[0]
        if sp[3] > 0:
            flags |= PoseFlag.MOTORS_ON
            if self.t_first_thrust_s is None:
                self.t_first_thrust_s = self.sim.t_s
        if self.commander.thrust_locked:
            flags |= PoseFlag.THRUST_LOCKED
        if self.sim.status[0] != ExitStatus.FLYING:
            flags |= PoseFlag.CRASHED
        pos, euler = x[POS].copy(), x[ATT].copy()
        if self.fault is not None:
            since = None if self.t_first_thrust_s is None else self.sim.t_s - self.t_first_thrust_s
            out = self.fault(since, pos, euler)
            if out is None:
                return None
            pos, euler = out
        return pos, tuple(euler), flags

    @property
    def position_m(self) -> np.ndarray:
        return self.sim.state[0, POS].copy()

    @property
    def crashed(self) -> bool:
        return bool(self.sim.status[0] != ExitStatus.FLYING)

