"""Off-board flight: an agiletrack tracker flying a Crazyflie through cflib.

The loop (thesis §3.1.3, §3.2.1): motion capture gives the pose at 100 Hz, the
tracker computes the radio setpoint off board, cflib's
``commander.send_setpoint(roll_deg, pitch_deg, yawrate_deg_s, thrust)`` sends
it (values exactly as the trackers output them, see
:mod:`agiletrack.core.firmware`), and the firmware's attitude stack flies it.

Firmware: ``FlightOptions.firmware`` (default ``current``, tag 2026.08, what a
Crazyflie flashed with a release today runs; :mod:`agiletrack.core.presets`).
The trackers are reset with ``SimConfig(firmware=...)`` and design for it, and
every thrust conversion here (the blind descent's thrust, the hover force read
back from the commands, the kernels' warm-up) is that preset's
(:func:`~agiletrack.core.setpoints.thrust_to_setpoint`,
:func:`~agiletrack.core.setpoints.setpoint_to_thrust`): the setpoint's thrust
field is the base PWM under ``thesis`` and the firmware's 16-bit thrust command
under ``legacy-2015`` and ``current``.

Mission: unlock (zero-thrust setpoints), take off vertically to the height of
the trajectory's first point, move to that point, hold there (the chosen
controller, freshly reset, so that the vehicle settles to that controller's own
hover and no integral wound up in the climb carries over), fly the trajectory
(the chosen controller reset again at its start), hold at its end, land
straight down from where the vehicle is, stop the motors on touch-down (both
the reference and the measured height within :data:`LANDED_HEIGHT_M` of the
floor; the reference waits below the floor for at most :data:`LAND_SETTLE_S`).
Take-off, move and landing are minimum-jerk legs (degree-5 B-splines, control points
``[A, A, A, B, B, B]``) of duration ``1.875 d / v_peak`` (at least
:data:`TRANSIT_MIN_S`), flown by the transit controller (``lqi`` by default);
the holds and the trajectory by the chosen controller, reset at the
trajectory's start as in ``track`` (hovering at rest at the first point,
integrators zero).

Clock: cycle ``k`` belongs to the wall-clock slot ``t0 + k dt`` (100 Hz); it
starts when a pose newer than the last one arrives inside the slot's window
``[t0 + (k - 0.9) dt, t0 + (k + 0.5) dt]``, or at the window's end with no new
pose (a missed frame).  Each fresh pose pulls the slot grid's phase half-way
toward its arrival, by at most 0.1 dt per cycle, so a 100 Hz motion-capture or
pose stream clocks the loop with the least delay and re-locks within a few
cycles after a late frame, while the loop's average rate stays 100 Hz whatever
the stream's rate.  The reference time of cycle ``k`` is ``k dt``,
the controllers' own step count.  Logging writes into preallocated arrays;
files are written after the flight.

State from pose: position as measured; attitude from the quaternion (ZYX);
velocity by the second-order backward difference on the pose time stamps
(exact under constant acceleration: no lag, which the trackers need; a 10 ms
low-pass on a first-order difference triples ``lqi``'s RMS), then an optional
first-order low-pass (time constant ``velocity_tau_s``, default
:data:`VELOCITY_TAU_S` = 0) for noisy motion capture; Euler-angle rates by the
same difference through the same low-pass, body rates from them (Eq. 2.2
kinematics; ``ppo``'s policy reads them: with a first-order difference its RMS
rises by 75 %).

Safety envelope (always on, :class:`SafetyEnvelope`): the geofence (x, y and
the ceiling; the floor is the lower limit) -> controlled descent; commanded
roll and pitch each clipped to ``max_tilt_deg`` (per axis, as the
trackers clip them, so that the default never changes a tracker's command) and
thrust to ``max_thrust_pwm``; no new pose
for ``pose_timeout_s`` -> blind descent; measured tilt over ``trip_tilt_deg``
-> motors off; link lost -> the loop ends (without a link only the firmware's
watchdog acts: level off after 0.5 s, motors off after 2 s); the first stop
request (Ctrl-C) -> controlled descent, the second -> motors off.

Controlled descent: the transit controller flies a minimum-jerk leg straight
down from the measured position at ``descent_speed_m_s`` peak, motors off on
touch-down.  Blind descent (no pose): first a brake (:class:`BlindDescent`: the
horizontal velocity the vehicle has once its attitude loop follows, from the last
pose and the last commanded attitude, braked at :data:`BLIND_BRAKE_TILT_DEG`), then
level attitude; thrust from the recent
hover thrust (the commanded vertical force, low-passed over the cycles of the hold
legs where the vehicle is airborne, near level and neither climbing nor commanded to,
kept within 0.8..1.25 of the model's ``m g``, which it starts from), accelerating at
``a`` = :data:`BLIND_ACCEL_M_S2` from the last measured climb rate ``w`` to
``-v`` (``v = descent_speed_m_s``), then constant; motors off after
``t_a + h_a / v + BLIND_SETTLE_S``, ``t_a = |w + v| / a`` and ``h_a`` the height
after it, from the last measured height ``h`` (after a brake: from the end of the
brake and its lag, the height held meanwhile), the settle at
:data:`BLIND_SETTLE_ACCEL_M_S2` downward (hovering at 1 m: 5.5 s with the defaults;
climbing at 1 m/s at 1 m: 8.2 s).

Structure: :class:`FlightLoop` holds the flight's state; its
:meth:`~FlightLoop.step` is one control period (a pose in, a setpoint out, the
transitions between the :class:`Mode` values inside).  :class:`SlotClock` is the
clock above and :class:`FlightLog` the log; :func:`fly` runs the three against a
link and a pose source.
"""

from __future__ import annotations

import contextlib
import enum
import logging
import math
import select
import socket
import threading
import time
import warnings
from dataclasses import dataclass, field
from urllib.parse import urlparse

import numpy as np

from agiletrack.control import make_controller
from agiletrack.control.base import Reference
from agiletrack.control.flatness import f_p, f_p_inverse, inner_loop_t63_s
from agiletrack.core.checks import parse_enum
from agiletrack.core.errors import ConfigError, MissingExtraError
from agiletrack.core.firmware import N_SETPOINT, SETPOINT_NAMES
from agiletrack.core.params import CRAZYFLIE, CrazyflieParams, VehicleName, vehicle_params
from agiletrack.core.plant import VELOCITY_TAU_S
from agiletrack.core.plant_runtime import backward_difference_weights
from agiletrack.core.presets import CURRENT, FirmwarePreset, firmware_preset
from agiletrack.core.setpoints import setpoint_to_thrust, thrust_to_setpoint
from agiletrack.core.sim import SimConfig
from agiletrack.core.state import (
    ATT,
    N_STATE,
    PHI,
    POS,
    PSI,
    THETA,
    VEL,
    VX,
    VY,
    VZ,
    P,
    Q,
    R,
    X,
    Y,
    Z,
)
from agiletrack.experiments.runner import LOG_COLUMNS, M_TO_CM, REF_LOG_COLUMNS, RMS_KEYS
from agiletrack.hardware.protocol import (
    POSE_PORT_OFFSET,
    POSE_RENEW_S,
    POSE_SUBSCRIBE,
    POSE_UNSUBSCRIBE,
    PoseFlag,
    quat_to_euler,
    unpack_pose,
)
from agiletrack.reference.trajectory import Trajectory, hover_trajectory

WINDOW_EARLY = 0.9  # a cycle's pose window opens this many periods before its slot ...
WINDOW_LATE = 0.5  # ... and closes this many after it
PLL_GAIN = 0.5  # the slot grid moves this fraction of a fresh pose's offset toward it ...
PLL_STEP = 0.1  # ... by at most this many periods per cycle (phase only: 100 Hz on average)
TRANSIT_MIN_S = 1.5
# decision: take-off, move and landing legs peak at most this fast (the thesis's fastest
# references reach ~2 m/s; a transit has no reason to be faster)
MAX_TRANSIT_SPEED_M_S = 2.0
LAND_BELOW_M = 0.02  # landing leg ends this far below the floor: a soft touch-down
LANDED_HEIGHT_M = 0.03  # motors off once both the reference and the vehicle are this low
LAND_SETTLE_S = 3.0  # the landing reference holds below the floor this long at most
UNLOCK_S = 0.3
STOP_S = 0.1
BLIND_ACCEL_M_S2 = 1.0
# decision: a blind descent first brakes the horizontal velocity at this tilt (g tan 30 deg
# = 5.7 m/s^2: 2 m/s is stopped in 0.35 s over 0.35 m), then flies level; the thrust is
# raised by 1 / cos(tilt) meanwhile, so that the height is held as level
BLIND_BRAKE_TILT_DEG = 30.0
HOVER_TILT_DEG = 5.0  # the hover force is learnt only this close to level (see below)
# the settle after the planned touch-down: the hover force less this acceleration's worth,
# so that a vehicle the open loop left up (a descent at 0.13 m/s, not 0.3, left 0.6 m)
# comes down under 1 m/s from up to 0.9 m, and one on the floor stays there
BLIND_SETTLE_S = 2.0
BLIND_SETTLE_ACCEL_M_S2 = 0.5
HOVER_EMA_S = 0.5  # hover thrust: low-pass of the commanded vertical force ...
SETTLED_ACC_M_S2 = 0.2  # ... while the reference's vertical acceleration ...
SETTLED_SPEED_M_S = 0.05  # ... and the measured climb rate are this small, airborne ...
AIRBORNE_M = 0.1  # ... this high above the floor (before any such cycle: m g) ...
HOVER_RANGE = (0.8, 1.25)  # ... and within this range of m g
RESYNC_PERIODS = 3  # a cycle later than this re-anchors the clock
MARGIN_S = 30.0  # log space beyond the planned mission (descents, stops)
_EULER_PSI = PSI - PHI  # yaw's place in an Euler triple (phi, theta, psi)


class FlyError(ConfigError):
    """Bad input or a failed set-up: one line, nothing sent to the vehicle."""


# ---------------------------------------------------------------- envelope
@dataclass(frozen=True)
class Geofence:
    """Axis-aligned box ``[lo_m, hi_m]``, NWU metres.  In flight x, y and the
    ceiling are enforced (the floor is the lower limit); a trajectory must lie
    within all six faces."""

    lo_m: tuple = (0.0, 0.0, 0.0)
    hi_m: tuple = (4.0, 4.0, 2.0)

    @classmethod
    def parse(cls, text: str) -> Geofence:
        try:
            v = [float(a) for a in text.split(",")]
        except ValueError:
            v = []
        if len(v) != 6 or not all(math.isfinite(a) for a in v):
            raise FlyError(f"--geofence: expected xmin,ymin,zmin,xmax,ymax,zmax in metres, "
                           f"got {text!r}")
        lo, hi = tuple(v[:3]), tuple(v[3:])
        if not all(h > lo_ for lo_, h in zip(lo, hi, strict=True)):
            raise FlyError(f"--geofence: each max must exceed its min, got {text!r}")
        return cls(lo, hi)

    def inside_flight(self, pos_m) -> bool:
        lo, hi = self.lo_m, self.hi_m
        return bool(lo[0] <= pos_m[0] <= hi[0] and lo[1] <= pos_m[1] <= hi[1]
                    and pos_m[2] <= hi[2])

    def first_outside(self, pos_m: np.ndarray):
        """Index of the first row of ``(T, 3)`` outside all six faces, or ``None``."""
        out = np.any((pos_m < np.asarray(self.lo_m)) | (pos_m > np.asarray(self.hi_m)), axis=1)
        idx = np.flatnonzero(out)
        return int(idx[0]) if idx.size else None


# The envelope's options are refused beyond what a Crazyflie survives (decisions, each
# with its reason; docs/hardware.md#the-safety-envelope):
ENVELOPE_LIMITS = {
    # more tilt loses height faster than the thrust can hold it (cos 60 deg = 0.5 of it)
    "max_tilt_deg": 60.0,
    "max_thrust_pwm": CRAZYFLIE.pwm_max,  # the 16-bit command's range
    # the firmware's own watchdog levels off after 0.5 s without setpoints: flying longer
    # than that on a stale pose is worse than what the vehicle would do alone
    "pose_timeout_s": 0.5,
    "trip_tilt_deg": 90.0,  # past 90 deg the vehicle is upside down
    # half the crash speed (CrazyflieParams.crash_speed_m_s, 1 m/s): a blind descent's
    # hover force may be off by 25 % and still touch down below it
    "descent_speed_m_s": 0.5 * CRAZYFLIE.crash_speed_m_s,
    # a fifth of the gyro's range, +-2000 deg/s (crazyflie-firmware 2026.08
    # src/hal/src/sensors_bmi088_bmp3xx.c:68): the estimator keeps its margin; no tracker
    # commands more than the trajectory's yaw rate
    "max_yawrate_deg_s": 400.0,
}


@dataclass(frozen=True)
class SafetyEnvelope:
    """Always-on limits (module docstring).  Defaults: the thesis's flight box
    (0..4, 0..4, 0..2 m), 45° roll and pitch (the trackers' own clip), thrust
    60000 (the firmware's ``MAX_THRUST``), 0.1 s pose timeout (10 frames), 70°
    trip tilt, 0.3 m/s descent, 200 deg/s yaw rate.  Each is refused beyond
    :data:`ENVELOPE_LIMITS`, and the trip tilt must exceed the commanded one."""

    geofence: Geofence = field(default_factory=Geofence)
    max_tilt_deg: float = 45.0
    max_thrust_pwm: float = 60000.0
    pose_timeout_s: float = 0.1
    trip_tilt_deg: float = 70.0
    descent_speed_m_s: float = 0.3
    max_yawrate_deg_s: float = 200.0

    def __post_init__(self) -> None:
        for name, limit in ENVELOPE_LIMITS.items():
            v = getattr(self, name)
            flag = f"--{name.replace('_', '-')}"
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise FlyError(f"{flag}: must be a positive number, got {v}")
            if v > limit:
                raise FlyError(f"{flag}: at most {limit:g} (docs/hardware.md#the-safety-"
                               f"envelope), got {v:g}")
        if self.trip_tilt_deg <= self.max_tilt_deg:
            raise FlyError(f"--trip-tilt-deg: must exceed --max-tilt-deg "
                           f"({self.max_tilt_deg:g}), got {self.trip_tilt_deg:g}")


@dataclass(frozen=True)
class FlightOptions:
    """The mission's schedule and the firmware the vehicle runs: ``firmware`` (a
    :class:`~agiletrack.core.presets.FirmwarePreset` or its name; default
    ``current``, what a Crazyflie flashed with a release today runs) sets the
    setpoint's thrust unit and what the trackers design for; ``vehicle`` (a
    :class:`~agiletrack.core.params.VehicleName` or its value, default ``cf21``) is the
    Crazyflie flown: its model is the trackers', its build of ``firmware`` the preset
    (a preset of another vehicle's build becomes this one's of the same name), and a
    vehicle whose firmware requires arming (the brushless) is armed after connecting."""

    hold_s: float = 2.0
    transit_speed_m_s: float = 0.75  # peak speed of take-off, move and landing legs
    transit_controller: str = "lqi"
    velocity_tau_s: float = VELOCITY_TAU_S
    dry_run: bool = False
    firmware: FirmwarePreset = CURRENT
    vehicle: VehicleName = VehicleName.CF21

    def __post_init__(self) -> None:
        v = parse_enum(VehicleName, self.vehicle, "FlightOptions.vehicle")
        object.__setattr__(self, "vehicle", v)
        f = self.firmware
        if isinstance(f, FirmwarePreset) and f.vehicle is not v:
            f = f.name.value
        object.__setattr__(self, "firmware", firmware_preset(f, v))

    @property
    def requires_arming(self) -> bool:
        """The vehicle's firmware keeps the motors off until armed
        (:attr:`~agiletrack.core.presets.FirmwarePreset.requires_arming`)."""
        return self.firmware.requires_arming


# ---------------------------------------------------------------- pose
@dataclass(frozen=True)
class PoseSample:
    seq: int
    t_s: float  # the source's time stamp [s]
    pos_m: np.ndarray
    quat_wxyz: np.ndarray
    recv_s: float  # time.perf_counter() at arrival
    flags: PoseFlag = PoseFlag.NONE


class SitlPoseSource:
    """The virtual Crazyflie's pose stream (see :mod:`agiletrack.hardware.sitl`)."""

    def __init__(self, host: str, port: int):
        self.host, self.port = host, port
        self.name = f"the pose stream at {host}:{port}"
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.connect((host, port))
        self._sock.setblocking(False)
        self._latest: PoseSample | None = None
        self._renewed_s = -math.inf

    def _renew(self) -> None:
        """Renew the subscription (the sitl drops one not renewed within 5 s)."""
        if time.perf_counter() - self._renewed_s >= POSE_RENEW_S:
            with contextlib.suppress(OSError):
                self._sock.send(POSE_SUBSCRIBE)
            self._renewed_s = time.perf_counter()

    def open(self, timeout_s: float) -> PoseSample:
        until = time.perf_counter() + timeout_s
        last_sub = -1.0
        while time.perf_counter() < until:
            if time.perf_counter() - last_sub > 0.2:
                with contextlib.suppress(OSError):
                    self._sock.send(POSE_SUBSCRIBE)
                last_sub = time.perf_counter()
            s = self.wait(-1, min(until, time.perf_counter() + 0.05))
            if s is not None:
                return s
        raise FlyError(f"no pose from {self.name} within {timeout_s:g} s "
                       "(is `agiletrack sitl` running on that port?)")

    def _drain(self) -> None:
        while True:
            try:
                data = self._sock.recv(128)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # nothing listening (ICMP refused): no data
                return
            p = unpack_pose(data)
            if p is not None and (self._latest is None or p.seq > self._latest.seq):
                self._latest = PoseSample(p.seq, p.t_s, p.pos_m, p.quat_wxyz,
                                          time.perf_counter(), p.flags)

    def wait(self, after_seq: int, until_s: float) -> PoseSample | None:
        """The newest pose with ``seq > after_seq``, waiting until ``until_s``
        (``time.perf_counter()``); ``None`` if none came."""
        while True:
            self._renew()
            self._drain()
            if self._latest is not None and self._latest.seq > after_seq:
                return self._latest
            remaining = until_s - time.perf_counter()
            if remaining <= 0:
                return None
            with contextlib.suppress(InterruptedError):
                select.select([self._sock], [], [], remaining)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._sock.send(POSE_UNSUBSCRIBE)
        self._sock.close()


class MocapPoseSource:
    """A rigid body from the ``motioncapture`` package (VICON, OptiTrack,
    Qualisys, ... as that package names them), read by a background thread.
    The motion-capture frame must be z-up, x and y as the flight's NWU frame,
    metres.  Time stamps are the arrival times.

    ``bodies`` (default ``[body]``): every rigid body the flight needs, read from one
    connection (``fly --swarm --bodies``, ``fly --avoid --obstacle-bodies``);
    :meth:`open` waits until each has been seen, :meth:`view` is one body's pose
    source, :meth:`latest` a body's newest pose."""

    def __init__(self, kind: str, host: str, body: str, *, bodies=None, flag: str = "--body"):
        self.kind, self.host, self.body = kind, host, body
        self.bodies = list(bodies) if bodies is not None else [body]
        self.flag = flag
        self.name = f"{kind} motion capture at {host}"
        self._cond = threading.Condition()
        self._poses: dict[str, PoseSample] = {}
        self._seen: set[str] = set()
        self._error: str | None = None
        self._frames = 0
        self._stop = False
        self._seq: dict[str, int] = {}

    @property
    def _latest(self) -> PoseSample | None:
        return self._poses.get(self.body)

    def _run(self) -> None:
        try:
            import motioncapture
            mc = motioncapture.connect(self.kind, {"hostname": self.host})
        except Exception as e:  # noqa: BLE001 (the C++ library raises RuntimeError and others)
            with self._cond:
                self._error = str(e).strip() or type(e).__name__
                self._cond.notify_all()
            return
        while not self._stop:
            try:
                mc.waitForNextFrame()
                bodies = mc.rigidBodies
            except Exception as e:  # noqa: BLE001
                with self._cond:
                    self._error = str(e).strip() or type(e).__name__
                    self._cond.notify_all()
                return
            now = time.perf_counter()
            with self._cond:
                self._frames += 1
                self._seen.update(bodies.keys())
                for name in self.bodies:
                    rb = bodies.get(name)
                    if rb is None:
                        continue
                    q = rb.rotation
                    pos = np.array(rb.position, dtype=float)
                    quat = np.array([q.w, q.x, q.y, q.z], dtype=float)
                    if np.all(np.isfinite(pos)) and np.all(np.isfinite(quat)):
                        seq = self._seq[name] = self._seq.get(name, 0) + 1
                        self._poses[name] = PoseSample(seq, now, pos, quat, now)
                self._cond.notify_all()

    def open(self, timeout_s: float) -> PoseSample:
        try:
            import motioncapture  # noqa: F401
        except ImportError:
            raise MissingExtraError("--mocap needs the motioncapture package: "
                                    "pip install 'agiletrack[fly]'") from None
        self._thread = threading.Thread(target=self._run, name="mocap", daemon=True)
        self._thread.start()
        until = time.perf_counter() + timeout_s
        with self._cond:
            while len(self._poses) < len(set(self.bodies)) and self._error is None:
                remaining = until - time.perf_counter()
                if remaining <= 0:
                    break
                self._cond.wait(remaining)
            if self._error is not None:
                if "unknown" in self._error.lower():
                    raise FlyError(f"--mocap: unknown motion capture type {self.kind!r} "
                                   "(types as the motioncapture package names them, e.g. "
                                   "vicon, optitrack, qualisys, vrpn, nokov, motionanalysis)")
                raise FlyError(f"--mocap: {self.name}: {self._error}")
            missing = [b for b in self.bodies if b not in self._poses]
            if missing:
                self._stop = True
                if self._frames == 0:
                    raise FlyError(f"--mocap: no frames from {self.name} within {timeout_s:g} s")
                seen = ", ".join(sorted(self._seen)) or "none"
                raise FlyError(f"{self.flag}: rigid body {missing[0]!r} is not in the frames of "
                               f"{self.name} (bodies seen: {seen})")
            return self._latest if self._latest is not None else self._poses[self.bodies[0]]

    def wait(self, after_seq: int, until_s: float, body: str | None = None) -> PoseSample | None:
        body = self.body if body is None else body
        with self._cond:
            while body not in self._poses or self._poses[body].seq <= after_seq:
                remaining = until_s - time.perf_counter()
                if remaining <= 0 or self._error is not None:
                    return None
                self._cond.wait(remaining)
            return self._poses[body]

    def latest(self, body: str) -> PoseSample:
        """The newest pose of ``body`` (after :meth:`open`)."""
        with self._cond:
            return self._poses[body]

    def view(self, body: str) -> MocapBody:
        """``body``'s pose source on this connection (its ``close`` leaves the connection
        open: close this)."""
        return MocapBody(self, body)

    def close(self) -> None:
        """Stop the reader; it must leave the C++ library before the interpreter exits."""
        self._stop = True
        th = getattr(self, "_thread", None)
        if th is not None:
            th.join(timeout=2.0)


class MocapBody:
    """One rigid body of a :class:`MocapPoseSource` read for several (a pose source)."""

    def __init__(self, rig: MocapPoseSource, body: str):
        self.rig, self.body = rig, body
        self.name = f"{rig.name}, body {body!r}"

    def wait(self, after_seq: int, until_s: float) -> PoseSample | None:
        return self.rig.wait(after_seq, until_s, self.body)

    def latest(self) -> PoseSample:
        return self.rig.latest(self.body)

    def close(self) -> None:
        """The connection is the rig's to close."""


class PoseEstimator:
    """Full state ``(12,)`` from poses (module docstring: the velocity filter)."""

    def __init__(self, tau_s: float = VELOCITY_TAU_S, order: int = 2):
        if not (math.isfinite(tau_s) and tau_s >= 0):
            raise FlyError(f"--velocity-tau-s: must be >= 0, got {tau_s}")
        self.tau_s = tau_s
        self.order = order
        self._prev = None
        self.state = np.zeros(N_STATE)
        self._t: float | None = None
        self._euler_rate = np.zeros(3)

    def update(self, t_s: float, pos_m, quat_wxyz) -> None:
        e = quat_to_euler(np.asarray(quat_wxyz, dtype=float))  # (phi, theta, psi)
        s = self.state
        if self._t is None:
            s[POS] = pos_m
            s[ATT] = e
            self._t = t_s
            return
        dt = t_s - self._t
        if dt <= 0:
            return
        e[_EULER_PSI] = s[PSI] + math.remainder(e[_EULER_PSI] - s[PSI], 2 * math.pi)  # continuous
        a = dt / (self.tau_s + dt)
        pos = np.asarray(pos_m, dtype=float)
        if self._prev is not None and self.order == 2:
            # second-order backward difference on (possibly uneven) stamps: exact for
            # constant acceleration, no lag
            t2, p2, e2 = self._prev
            h1, h2 = dt, self._t - t2
            # the plant model's formula, as plain Python (no compile in the flight loop)
            c0, c1, c2 = backward_difference_weights.py_func(h1, h2)
            raw = c0 * pos - c1 * s[POS] + c2 * p2
            raw_e = c0 * e - c1 * s[ATT] + c2 * e2
        else:
            raw = (pos - s[POS]) / dt
            raw_e = (e - s[ATT]) / dt
        s[VEL] += a * (raw - s[VEL])
        self._euler_rate += a * (raw_e - self._euler_rate)
        self._prev = (self._t, s[POS].copy(), s[ATT].copy())
        s[POS] = pos
        s[ATT] = e
        phi, theta, _ = e
        dphi, dtheta, dpsi = self._euler_rate
        s[P] = dphi - dpsi * math.sin(theta)
        s[Q] = dtheta * math.cos(phi) + dpsi * math.cos(theta) * math.sin(phi)
        s[R] = -dtheta * math.sin(phi) + dpsi * math.cos(theta) * math.cos(phi)
        self._t = t_s


# ---------------------------------------------------------------- link
class CflibLink:
    """cflib's ``Crazyflie`` on one URI: connect with a time-out, send setpoints,
    notice a lost link."""

    def __init__(self, uri: str, arm: bool = False, flag: str = "--uri"):
        self.uri = uri
        self.flag = flag  # the option that named the URI, for the messages
        self.arm = bool(arm)  # send cflib's arming request after connecting, disarm at close
        self.lost = threading.Event()
        self.lost_reason = ""
        self.cf = None
        self.sent = 0

    def open(self, timeout_s: float) -> None:
        try:
            import cflib.crtp
            from cflib.crazyflie import Crazyflie
        except ImportError:
            raise MissingExtraError("fly needs the cflib package: "
                                    "pip install 'agiletrack[fly]'") from None
        log = logging.getLogger("cflib")
        if not log.handlers:
            log.addHandler(logging.NullHandler())  # cflib logs its warnings; keep them off stderr
            log.propagate = False
        cflib.crtp.init_drivers()
        cf = Crazyflie(rw_cache=None)
        done = threading.Event()
        failure: list[str] = []

        def connected(uri):
            done.set()

        def failed(uri, msg):
            failure.append(str(msg).strip().splitlines()[0] if str(msg).strip() else "failed")
            done.set()

        def lost(uri, msg):
            self.lost_reason = str(msg).strip().splitlines()[0] if str(msg).strip() else "lost"
            self.lost.set()

        cf.connected.add_callback(connected)
        cf.connection_failed.add_callback(failed)
        cf.connection_lost.add_callback(lost)
        cf.open_link(self.uri)
        if not done.wait(timeout_s):
            cf.close_link()
            raise FlyError(f"{self.flag} {self.uri}: no answer within {timeout_s:g} s "
                           "(vehicle on? radio or address right?)")
        if failure:
            reason = failure[0]
            if "refused" in "".join(failure).lower() or "Error communicating" in reason:
                reason = "nothing answers there (connection refused)"
            raise FlyError(f"{self.flag} {self.uri}: cannot connect: {reason}")
        self.cf = cf
        if self.arm:
            self._arming(cf, True)

    @staticmethod
    def _arming(cf, arm: bool) -> None:
        """cflib's arming request; on a firmware before CRTP protocol 12 cflib sends the
        platform port's legacy request instead, and warns (a Python warning on stderr, in the
        middle of fly's lines): that fallback arms the vehicle as well, so the warning is not
        shown."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            cf.supervisor.send_arming_request(arm)

    def send(self, roll_deg: float, pitch_deg: float, yawrate_deg_s: float,
             thrust_pwm: int) -> None:
        if self.cf is not None and not self.lost.is_set():
            self.cf.commander.send_setpoint(roll_deg, pitch_deg, yawrate_deg_s, thrust_pwm)
            self.sent += 1

    def close(self, send_stop: bool = True) -> None:
        """Stop the motors (commander-generic ``STOP``; not with ``send_stop=False``: a
        set-up that failed sends nothing) and close the link."""
        if self.cf is not None:
            cf, self.cf = self.cf, None
            if not self.lost.is_set():
                if send_stop:
                    cf.commander.send_stop_setpoint()
                if self.arm:  # armed in open(): disarmed whatever happened since
                    self._arming(cf, False)
            cf.close_link()


# ---------------------------------------------------------------- mission
@dataclass
class Leg:
    name: str
    controller_name: str
    traj: object
    n_cycles: int
    ref: np.ndarray  # (n_cycles, 5, 3); a live leg's: (capacity, 5, 3), the rows flown
    controller: object = None
    # a live leg (fly --avoid): its reference is re-planned every cycle by this planner
    # (``update(t_s, pos_xy, vel_xy)``, ``trajectory``), ``extra_cycles`` held after its end
    live: object = None
    extra_cycles: int = 0


# decision: a stopped tracked segment (the swarm's separation guard) brakes at the blind
# descent's deceleration (g tan 30 deg = 5.7 m/s^2), then holds where it stopped
BRAKE_TILT_DEG = BLIND_BRAKE_TILT_DEG
SEPARATION_GUARD = "separation guard"  # the safety event of a vehicle the guard stopped


def _brake_profile_peak() -> float:
    """The peak of ``|f''(s)|`` on ``[0, 1]`` for the brake's degree-5 Bezier profile
    ``f`` (control values ``0, 1/5, 2/5, 1/2, 1/2, 1/2``: unit speed at the start, at rest
    at ``1/2`` with no acceleration at either end): the brake of speed ``v`` over ``T``
    peaks at ``v / T`` times this."""
    from math import comb
    c = np.array([0.0, 0.2, 0.4, 0.5, 0.5, 0.5])
    s = np.linspace(0.0, 1.0, 2001)
    d2 = 20.0 * sum(comb(3, i) * s ** i * (1 - s) ** (3 - i) * (c[i + 2] - 2 * c[i + 1] + c[i])
                    for i in range(4))
    return float(np.max(np.abs(d2)))


BRAKE_PROFILE_PEAK = _brake_profile_peak()


def brake_trajectory(pos_m, vel_m_s, accel_m_s2: float, t0_s: float = 0.0,
                     yaw_rad: float = 0.0) -> Trajectory:
    """From ``pos_m`` at ``vel_m_s`` (no acceleration) to rest at
    ``pos_m + vel_m_s T / 2``, no acceleration there (a degree-5 Bezier: control points
    ``p, p + vT/5, p + 2vT/5, q, q, q``), over ``T`` such that the deceleration peaks at
    ``accel_m_s2`` (at least ``TRANSIT_MIN_S / 5``); then it holds there."""
    p = np.asarray(pos_m, dtype=float)
    v = np.asarray(vel_m_s, dtype=float)
    T = max(0.2 * TRANSIT_MIN_S, BRAKE_PROFILE_PEAK * float(np.linalg.norm(v)) / accel_m_s2)
    q = p + 0.5 * T * v
    return Trajectory([t0_s] * 6 + [t0_s + T] * 6,
                      [p, p + 0.2 * T * v, p + 0.4 * T * v, q, q, q], yaw_rad=yaw_rad,
                      source="<brake>")


def min_jerk(a_m, b_m, peak_speed_m_s: float, t0_s: float = 0.0, yaw_rad: float = 0.0):
    """Degree-5 B-spline from ``a`` to ``b`` at rest at both ends, control points
    ``[a, a, a, b, b, b]`` (the minimum-jerk profile), duration
    ``1.875 |b - a| / peak_speed`` but at least :data:`TRANSIT_MIN_S`, holding
    ``yaw_rad``."""
    a = np.asarray(a_m, dtype=float)
    b = np.asarray(b_m, dtype=float)
    d = float(np.linalg.norm(b - a))
    T = max(TRANSIT_MIN_S, 1.875 * d / peak_speed_m_s)
    return Trajectory([t0_s] * 6 + [t0_s + T] * 6, [a, a, a, b, b, b], yaw_rad=yaw_rad,
                      source="<leg>")


def _span_cycles(traj, dt: float) -> int:
    """Control cycles of a trajectory's span, its end included."""
    return math.floor(traj.duration_s / dt + 1e-9) + 1


def _leg(name, controller_name, traj, extra_s, dt, config, n_cycles: int | None = None,
         controller=None) -> Leg:
    """A leg flying ``traj`` then holding its end for ``extra_s`` (or ``n_cycles`` in all);
    ``controller``: a ``controller_name`` tracker made before, reset here (making one
    solves its Riccati equations: about 20 ms, too long inside a control period)."""
    n = _span_cycles(traj, dt) + round(extra_s / dt) if n_cycles is None else n_cycles
    ref = traj.evaluate_all(traj.t_start_s + np.arange(n) * dt)
    ctrl = (make_controller(controller_name, model_params=config.params) if controller is None
            else controller)
    ctrl.reset(1, config, [traj])
    return Leg(name, controller_name, traj, n, ref, ctrl)


def _live_leg(name, controller_name, planner, extra_s, dt, config) -> Leg:
    """The tracked leg of ``fly --avoid``: ``planner.trajectory`` re-planned every cycle,
    room for it slowed by ``planner.config.max_slowdown`` in all."""
    traj = planner.trajectory
    extra = round(extra_s / dt)
    slow = float(getattr(planner.config, "max_slowdown", 1.0))
    capacity = math.floor(traj.duration_s * slow / dt + 1e-9) + 1 + extra
    leg = _leg(name, controller_name, traj, 0.0, dt, config, n_cycles=capacity)
    leg.n_cycles = _span_cycles(traj, dt) + extra
    leg.live, leg.extra_cycles = planner, extra
    return leg


def warm_up(controller_name: str, traj, config, params: CrazyflieParams = CRAZYFLIE) -> None:
    """Load every compiled kernel the flight will call, before the motors are unlocked.

    The first call of a numba kernel in a process loads it from the cache (about 1 s
    here, more on a cold cache) and the thrust conversions and most trackers run
    kernels.  Inside the loop that stall would fall between the unlock and the
    take-off: after 0.5 s without a setpoint the commander's watchdog levels off and
    locks the thrust again until a zero-thrust packet, so the vehicle never takes off.
    A throwaway controller of the same kind flies one step at the trajectory's start
    (the flight's own controllers never see it), then the thrust <-> setpoint
    conversions of ``config.firmware`` run once."""
    leg = _leg("warm-up", controller_name, traj, 0.0, config.control_dt_s, config)
    state = np.zeros(N_STATE)
    state[POS] = leg.ref[0, 0]
    throwaway_step(leg, state)
    fw = config.firmware
    setpoint_to_thrust(thrust_to_setpoint(np.array([params.mass_kg * params.gravity_m_s2]), params,
                                          fw), params, fw)


def throwaway_step(leg: Leg, state) -> None:
    """One command of ``leg``'s tracker at its first reference sample from ``state``
    ``(12,)`` (a tracker never flown again: :func:`warm_up`, ``fly --swarm``'s ready check)."""
    leg.controller(np.asarray(state, dtype=float)[None, :].copy(),
                   Reference.from_samples(0.0, leg.ref[None, 0], [leg.traj.yaw_rad]))


def plan_mission(ground_m, traj, controller: str, options: FlightOptions, config, *,
                 hold_before_cycles: int | None = None, hold_after_cycles: int | None = None,
                 planner=None) -> list[Leg]:
    """Take-off, move, trajectory, landing legs (module docstring).  ``hold_before_cycles``
    and ``hold_after_cycles`` (default: ``options.hold_s``'s) are the holds before and
    after the trajectory in control cycles (``fly --swarm`` pads them so that every
    vehicle's trajectory starts, and its landing begins, in the same cycle); ``planner``
    makes the trajectory leg live (:func:`_live_leg`, ``fly --avoid``; ``traj`` is then its
    first reference)."""
    dt = config.control_dt_s
    after_s = options.hold_s if hold_after_cycles is None else hold_after_cycles * dt
    g = np.asarray(ground_m, dtype=float)
    start = traj.evaluate(traj.t_start_s, 0)[0]
    end = traj.evaluate(traj.t_end_s, 0)[0]
    v = options.transit_speed_m_s
    above = np.array([g[0], g[1], start[2]])
    # the legs before the trajectory hold its first yaw, the landing its last (a yaw
    # spline ends turned): no yaw step at a leg's start
    yaw0, yaw1 = (float(y) for y in traj.yaw([traj.t_start_s, traj.t_end_s]))
    legs = [_leg("takeoff", options.transit_controller, min_jerk(g, above, v, yaw_rad=yaw0),
                 0.0, dt, config)]
    if np.linalg.norm(start - above) > 0.01:
        legs.append(_leg("move", options.transit_controller,
                         min_jerk(above, start, v, yaw_rad=yaw0), 0.0, dt, config))
    if hold_before_cycles is None and options.hold_s > 0:  # settle, with no integral
        legs.append(_leg("hold", controller, hover_trajectory(start, options.hold_s, yaw0),
                         0.0, dt, config))  # wound up in the climb
    elif hold_before_cycles:
        legs.append(_leg("hold", controller,
                         hover_trajectory(start, max(hold_before_cycles - 1, 1) * dt, yaw0),
                         0.0, dt, config, n_cycles=hold_before_cycles))
    legs.append(_leg("track", controller, traj, after_s, dt, config) if planner is None
                else _live_leg("track", controller, planner, after_s, dt, config))
    land = np.array([end[0], end[1], g[2] - LAND_BELOW_M])
    legs.append(_leg("land", options.transit_controller, min_jerk(end, land, v, yaw_rad=yaw1),
                     LAND_SETTLE_S, dt, config))
    return legs


# decision: a yaw spline may use this share of the envelope's yaw-rate clip; the rest is the
# trackers' room for their yaw feedback on top of the rate they feed forward
YAW_RATE_SHARE = 0.75


def check_trajectory_yaw_rate(traj, max_yawrate_deg_s: float, dt_s: float) -> None:
    """A trajectory that turns faster than ``YAW_RATE_SHARE`` of the envelope's yaw-rate
    clip is refused before the flight (its yaw rate would be clipped in the air)."""
    if not traj.turns:
        return
    t = _flight_grid(traj, dt_s)
    rate = np.degrees(np.abs(traj.yaw(t, 1)))
    i = int(np.argmax(rate))
    allowed = YAW_RATE_SHARE * max_yawrate_deg_s
    if rate[i] > allowed:
        raise FlyError(f"{traj.source}: trajectory: turns at {rate[i]:.0f} deg/s at t = "
                       f"{t[i] - traj.t_start_s:.2f} s, more than {allowed:.0f} deg/s "
                       f"({100 * YAW_RATE_SHARE:.0f} % of --max-yawrate-deg-s "
                       f"{max_yawrate_deg_s:g}); slow it (trajectory scale --time-scale) or "
                       "raise --max-yawrate-deg-s")


def _flight_grid(traj, dt_s: float) -> np.ndarray:
    """The control steps of the trajectory's span, its end included."""
    return np.arange(traj.t_start_s, traj.t_end_s + dt_s / 2, dt_s)


def check_trajectory_in_fence(traj, fence: Geofence, dt_s: float) -> None:
    t = _flight_grid(traj, dt_s)
    pos = traj.evaluate(t, 0)
    i = fence.first_outside(pos)
    if i is not None:
        p = pos[i]
        raise FlyError(f"{traj.source}: trajectory: leaves the geofence "
                       f"{list(fence.lo_m)}..{list(fence.hi_m)} m at t = {t[i]:.2f} s, "
                       f"position ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m "
                       "(move it, or widen --geofence)")


# ---------------------------------------------------------------- flight
@dataclass
class FlightResult:
    metrics: dict
    log: dict
    events: list
    completed: bool
    safety_event: str | None
    legs: tuple = ()  # the mission's leg names, by the log's ``leg`` index


class Mode(enum.IntEnum):
    """The flight loop's modes (module docstring); the value is the log's ``mode`` column."""

    UNLOCK = 0  # zero-thrust setpoints: the firmware's thrust lock opens
    MISSION = 1  # the planned legs: take-off, move, hold, trajectory, landing
    DESCENT = 2  # controlled descent: a minimum-jerk leg straight down, closed loop
    BLIND = 3  # blind descent: no pose; level attitude, thrust from the hover force
    STOP = 4  # motors off: zero setpoints for STOP_S, then the loop ends

    @property
    def label(self) -> str:
        """The mode in words, as the documentation names it (``"blind-descent"``)."""
        return "blind-descent" if self is Mode.BLIND else self.name.lower()


AIRBORNE_MODES = (Mode.MISSION, Mode.DESCENT)  # closed loop on the pose
TRIP_MODES = (Mode.MISSION, Mode.DESCENT, Mode.BLIND)  # the tilt trip watches these
LANDING_LEGS = ("land", "descent")  # legs that end with a touch-down
_SP_TILT = slice(SETPOINT_NAMES.index("roll_deg"), SETPOINT_NAMES.index("pitch_deg") + 1)
_SP_THRUST = SETPOINT_NAMES.index("thrust_pwm")
_SP_YAWRATE = SETPOINT_NAMES.index("yawrate_deg_s")
_REF_ACC = 2  # a reference sample's rows (5, 3): position, velocity, acceleration, ...


def setpoint_attitude_rad(sp) -> tuple[float, float]:
    """The roll and pitch [rad] a setpoint ``(4,)`` asks for, in the state's convention
    (:func:`~agiletrack.core.setpoints.radio_setpoint` writes them in degrees as they are)."""
    return math.radians(float(sp[0])), math.radians(float(sp[1]))


def tilt_rad(state) -> float:
    """The angle between the body's z axis and the vertical [rad], from a state ``(12,)``."""
    return math.acos(max(-1.0, min(1.0, math.cos(state[PHI]) * math.cos(state[THETA]))))


@dataclass(frozen=True)
class BlindDescent:
    """An open-loop descent without pose (module docstring), planned whole at the loss
    (:attr:`setpoints`, one row per cycle).

    Vertically: the hover force scaled by ``(g + a_z) / g``; ``a_z`` takes the climb
    rate at the loss to ``-v`` at :data:`BLIND_ACCEL_M_S2`, then is zero.
    Horizontally: first a brake, the acceleration ``g tan(BLIND_BRAKE_TILT_DEG)``
    against the horizontal velocity the vehicle will have, for ``|w| / a`` of command;
    then level.  The attitude is modelled as the firmware flies it, a first-order
    response of time constant ``tau_s`` (the attitude loop's t63) from the last
    measured attitude toward the last command, then toward the brake's: ``w`` is the
    last measured velocity plus that attitude's acceleration (level flight assumed)
    over the pose's age and ``tau_s`` (a first-order lag delays a command's start and
    its end alike), and the thrust divides the vertical force by the modelled
    ``cos(phi) cos(theta)`` (so that tilting to brake, or back to level, does not
    climb).  Motors off after ``n_cycles``."""

    k0: int  # the cycle it started in
    t_acc_s: float  # how long it accelerates vertically
    az_m_s2: float  # the vertical acceleration meanwhile
    total_s: float  # until the motors stop
    n_cycles: int
    force_n: float  # the hover force it starts from
    brake_s: float  # how long the brake is commanded
    brake_speed_m_s: float  # the horizontal speed it brakes
    setpoints: np.ndarray  # (n_cycles, 4), the radio setpoints

    @classmethod
    def plan(cls, k0: int, x, floor_m: float, force_n: float, dt_s: float, *,
             envelope: SafetyEnvelope, flight=None) -> BlindDescent:
        """From the state ``x (12,)`` measured last, over the floor at ``floor_m``;
        ``flight = (params, firmware, tau_s, age_s, (phi_cmd, theta_cmd))``: the model,
        its firmware preset, the attitude loop's time constant, the pose's age and the
        last commanded roll and pitch (default: the nominal Crazyflie, ``current``, no
        lag, the measured attitude)."""
        params, firmware, tau_s, age_s, cmd = (
            flight if flight is not None
            else (CRAZYFLIE, CURRENT, 0.0, 0.0, (float(x[PHI]), float(x[THETA]))))
        g = params.gravity_m_s2
        height_m, vz_m_s = max(float(x[Z]) - floor_m, 0.0), float(x[VZ])
        v, a = envelope.descent_speed_m_s, BLIND_ACCEL_M_S2
        az = -a if vz_m_s > -v else a  # from the climb rate at the loss to -v
        t_acc = abs(vz_m_s + v) / a
        psi = float(x[PSI])
        meas = np.array([float(x[PHI]), float(x[THETA])])
        cmd = np.asarray(cmd, dtype=float)

        def accel_h(att) -> np.ndarray:
            b3 = f_p(1.0, att[0], att[1], psi, 1.0)
            return g * b3[:2] / b3[2] if b3[2] > 0 else np.zeros(2)

        # the attitude at the detection, and its mean over the age (first order to cmd)
        if tau_s > 0:
            e = math.exp(-age_s / tau_s)
            att0 = cmd + (meas - cmd) * e
            mean = cmd + (meas - cmd) * (tau_s / age_s * (1.0 - e) if age_s > 0 else 1.0)
        else:
            att0, mean = cmd, cmd
        w = np.array([float(x[VX]), float(x[VY])]) + age_s * accel_h(mean) + tau_s * accel_h(att0)
        speed_h = float(np.hypot(w[0], w[1]))
        a_brake = g * math.tan(math.radians(min(BLIND_BRAKE_TILT_DEG, envelope.max_tilt_deg)))
        brake_s = speed_h / a_brake
        if brake_s < 0.5 * dt_s:  # less than a cycle's worth: none
            brake_s = 0.0
        # the height is held while braking and while the attitude follows (its transient
        # would disturb the descent's start); then the descent profile.  Not when falling
        # faster than the descent: that is slowed at once (holding the climb rate would
        # keep the fall)
        t_hold = brake_s + tau_s if brake_s > 0 and vz_m_s >= -v else 0.0
        h_hold = max(height_m + vz_m_s * t_hold, 0.0)
        h_acc = max(h_hold + vz_m_s * t_acc + 0.5 * az * t_acc * t_acc, 0.0)
        t_down = t_hold + t_acc + h_acc / v
        total = t_down + BLIND_SETTLE_S
        n = round(total / dt_s)
        decay = math.exp(-dt_s / tau_s) if tau_s > 0 else 0.0
        att = att0.copy()
        rows = np.zeros((n, 4))
        force_v = np.empty(n)
        for j in range(n):
            t = j * dt_s
            az_j = (0.0 if t < t_hold else az if t < t_hold + t_acc
                    else -BLIND_SETTLE_ACCEL_M_S2 if t >= t_down else 0.0)
            c = np.zeros(2)
            if t < brake_s:
                u = np.array([[-w[0] / speed_h * a_brake, -w[1] / speed_h * a_brake, g + az_j]])
                _, phi, theta = f_p_inverse(u, np.array([psi]), params.mass_kg)
                c = np.array([float(phi[0]), float(theta[0])])
            rows[j, 0], rows[j, 1] = math.degrees(c[0]), math.degrees(c[1])
            cos_m = max(math.cos(att[0]) * math.cos(att[1]), 0.5)
            force_v[j] = force_n * (g + az_j) / g / cos_m
            att = c + (att - c) * decay  # the modelled attitude at the next cycle
        if n:
            rows[:, 3] = thrust_to_setpoint(force_v, params, firmware)
        return cls(k0, t_acc, az, total, n, force_n, brake_s, speed_h, rows)

    def setpoint(self, j: int) -> np.ndarray:
        """The setpoint ``(4,)`` of its cycle ``j`` (from 0)."""
        return self.setpoints[j].copy()


@dataclass(frozen=True)
class Cycle:
    """One control period of :class:`FlightLoop`: the setpoint to send and what the log keeps."""

    t_s: float  # reference time of the cycle, k dt
    roll_deg: float
    pitch_deg: float
    yawrate_deg_s: float
    thrust_pwm: int  # as sent (0 on a dry run)
    mode: Mode  # after this cycle's transitions
    leg: int  # index of the mission leg flown, -1 outside the mission
    ref: np.ndarray | None  # the reference sample (5, 3) flown, None without one
    state: np.ndarray  # the estimated state (12,) the cycle used
    flags: PoseFlag  # of the newest pose
    pose_recv_s: float  # arrival of the newest pose (the clock of FlightLoop)
    control_s: float  # time spent in the command
    fresh: bool  # a new pose came this cycle
    ref_yaw_rad: float = math.nan  # the reference yaw flown, NaN without a reference


class FlightLoop:
    """The flight's state and its control period (module docstring): the mission's
    legs, the safety envelope's checks and the mode transitions.

    :meth:`step` is one control period: the newest pose (``None`` when none came)
    in, one :class:`Cycle` (the setpoint) out.  The caller runs the clock, sends
    the setpoint and keeps the log (:func:`fly`), reports a lost link
    (:meth:`link_lost`) or a full log (:meth:`log_full`), and ends with
    :meth:`finish` and :meth:`result`.  ``clock`` (seconds, monotonic) times the
    command; pose ages are differences of the ``now_s`` given to :meth:`step` and
    the poses' ``recv_s``, so a test can run the loop on a clock of its own.
    """

    def __init__(self, traj, controller: str, envelope: SafetyEnvelope | None = None,  # noqa: PLR0913
                 options: FlightOptions | None = None, *, first_pose: PoseSample,
                 on_event=None, clock=time.perf_counter, hold_before_cycles: int | None = None,
                 hold_after_cycles: int | None = None, planner=None, unlock_s: float = UNLOCK_S):
        self.envelope = env = envelope if envelope is not None else SafetyEnvelope()
        self.options = opt = options if options is not None else FlightOptions()
        self.firmware = opt.firmware
        # what the trackers design for: the vehicle's nominal model, its firmware build
        self.config = SimConfig(params=vehicle_params(opt.vehicle), firmware=self.firmware)
        self.dt_s = dt = self.config.control_dt_s
        self.params = self.config.params
        self.controller_name = controller
        self._clock = clock
        self._on_event = on_event
        if not env.geofence.inside_flight(first_pose.pos_m):
            x = first_pose.pos_m
            raise FlyError(f"the vehicle at ({x[0]:.2f}, {x[1]:.2f}, {x[2]:.2f}) m is outside "
                           f"the geofence {list(env.geofence.lo_m)}..{list(env.geofence.hi_m)} m")
        self.estimator = PoseEstimator(opt.velocity_tau_s)
        self.estimator.update(first_pose.t_s, first_pose.pos_m, first_pose.quat_wxyz)
        self.ground_m = first_pose.pos_m.copy()
        self.legs = plan_mission(self.ground_m, traj, controller, opt, self.config,
                                 hold_before_cycles=hold_before_cycles,
                                 hold_after_cycles=hold_after_cycles, planner=planner)
        # transit trackers for a descent and a brake, made now (not inside a period)
        self._spares = [make_controller(opt.transit_controller, model_params=self.params)
                        for _ in range(2)]
        self._check_legs_in_fence()
        warm_up(controller, traj, self.config, self.params)
        self.n_unlock = round(unlock_s / dt)
        self.n_stop = max(1, round(STOP_S / dt))
        #: cycles the log holds: the planned mission and MARGIN_S for descents and stops
        self.n_max = (self.n_unlock + sum(leg.ref.shape[0] for leg in self.legs)
                      + round(MARGIN_S / dt))
        self.events: list = []
        self.mode = Mode.UNLOCK
        self.k = 0  # the cycle number
        self.leg_i = 0  # mission leg ...
        self.leg_j = 0  # ... and its cycle (the descent's cycle in DESCENT)
        self.ref_yaw_rad = math.nan  # the reference yaw of the leg flown this cycle
        self.descent: Leg | None = None
        self.blind: BlindDescent | None = None
        self.stop_left = self.n_stop
        self.safety_event: str | None = None  # the first safety event
        self.completed = False
        self.crashed = False
        self.fence_breach = False
        self.done = False  # the loop has ended: no more cycles
        self.hover_force_n = self.params.weight_n
        self._handled_stops = 0
        self._trip_rad = math.radians(env.trip_tilt_deg)
        # the attitude loop's time constant on the model: the lag a blind brake allows for
        self._attitude_lag_s = inner_loop_t63_s(self.firmware, self.params)
        self._hover_tilt_rad = math.radians(HOVER_TILT_DEG)
        self._last_attitude_rad = (0.0, 0.0)  # the last roll, pitch commanded (model frame)
        self.last_seq = first_pose.seq
        self.last_recv_s = first_pose.recv_s
        self.flags = PoseFlag(first_pose.flags)

    def _check_legs_in_fence(self) -> None:
        for leg in self.legs:
            if leg.name != "track":
                i = self.envelope.geofence.first_outside(
                    leg.ref[:, 0] + np.array([0, 0, LAND_BELOW_M + 1e-9]))
                if i is not None:
                    raise FlyError(f"the {leg.name} leg would leave the geofence at "
                                   f"{leg.ref[i, 0].round(2).tolist()} m")

    # ---- bookkeeping
    @property
    def state(self) -> np.ndarray:
        """The estimated state ``(12,)``."""
        return self.estimator.state

    @property
    def succeeded(self) -> bool:
        """The mission completed with no safety event."""
        return self.completed and self.safety_event is None

    def _event(self, t_s: float, text: str) -> None:
        self.events.append({"t_s": round(t_s, 3), "event": text})
        if self._on_event is not None:
            self._on_event(t_s, text)

    def _flag(self, safety_event: str) -> None:
        """Note a safety event; the first one names the flight's outcome."""
        self.safety_event = self.safety_event or safety_event

    def take_pose(self, sample: PoseSample) -> None:
        """A new pose: the state estimate and the pose bookkeeping."""
        self.estimator.update(sample.t_s, sample.pos_m, sample.quat_wxyz)
        self.last_seq, self.last_recv_s = sample.seq, sample.recv_s
        self.flags = PoseFlag(sample.flags)

    # ---- the control period
    def step(self, sample: PoseSample | None, now_s: float, stop_requests: int = 0, *,
             fresh: bool | None = None) -> Cycle:
        """One control period: ``sample`` the pose that came (``None``: none), ``now_s``
        the cycle's start on the poses' ``recv_s`` clock, ``stop_requests`` how many
        stop requests have come so far.  Sets :attr:`done` when the loop has ended.
        ``fresh``: a caller that took this cycle's pose itself (:meth:`take_pose`, to
        look at every vehicle first: ``fly --swarm``) passes ``None`` as ``sample`` and
        whether a new pose came."""
        if sample is not None:
            self.take_pose(sample)
        fresh = sample is not None if fresh is None else fresh
        t_s = self.k * self.dt_s
        x = self.estimator.state
        self._check_safety(x, now_s - self.last_recv_s, stop_requests, t_s)
        c0 = self._clock()
        sp, ref = self._command(x, t_s)
        control_s = self._clock() - c0
        sp = self._limit(sp, t_s)
        self._track_hover_force(sp, ref, x)
        if self.mode in AIRBORNE_MODES:
            self._last_attitude_rad = setpoint_attitude_rad(sp)
        thrust = 0 if self.options.dry_run else round(sp[_SP_THRUST])
        cycle = Cycle(t_s=t_s, roll_deg=float(sp[0]), pitch_deg=float(sp[1]),
                      yawrate_deg_s=float(sp[2]), thrust_pwm=thrust, mode=self.mode,
                      leg=self.leg_i if self.mode == Mode.MISSION else -1, ref=ref,
                      state=x.copy(), flags=self.flags, pose_recv_s=self.last_recv_s,
                      control_s=control_s, fresh=fresh,
                      ref_yaw_rad=self.ref_yaw_rad if ref is not None else math.nan)
        self.k += 1
        if self.mode == Mode.STOP:
            self.stop_left -= 1
            if self.stop_left <= 0:
                self.done = True
        return cycle

    # ---- safety, most severe first
    def _check_safety(self, x, pose_age_s: float, stop_requests: int, t_s: float) -> None:
        airborne = self.mode in AIRBORNE_MODES
        self._on_stop_requests(stop_requests, airborne, t_s)
        self._check_tilt(x, t_s)
        if airborne and self.mode != Mode.STOP and pose_age_s > self.envelope.pose_timeout_s:
            self._flag("pose lost")
            self._start_blind(f"no pose for {pose_age_s * 1e3:.0f} ms", t_s, pose_age_s)
        self._check_geofence(x, t_s)
        if self.flags & PoseFlag.CRASHED and not self.crashed:  # the vehicle reports a crash
            self.crashed = True
            self._flag("crashed")
            if self.mode != Mode.STOP:
                self._start_stop("the vehicle reports a crash", t_s)

    def _on_stop_requests(self, count: int, airborne: bool, t_s: float) -> None:
        """The first stop request: controlled descent; the second (or any on the
        ground): motors off."""
        if count <= self._handled_stops:
            return
        self._handled_stops = count
        if self.mode == Mode.STOP:
            return
        self._flag("stop requested")
        if count >= 2 or not airborne:
            self._start_stop("stop requested", t_s)
        else:
            self._start_descent("stop requested (again: motors off)", t_s)

    def _check_tilt(self, x, t_s: float) -> None:
        tilt = tilt_rad(x)
        if self.mode in TRIP_MODES and tilt > self._trip_rad and not self.options.dry_run:
            self._flag("tilt trip")
            self.crashed = True
            self._start_stop(f"measured tilt {math.degrees(tilt):.0f} deg over "
                             f"{self.envelope.trip_tilt_deg:g} deg", t_s)

    def _check_geofence(self, x, t_s: float) -> None:
        if (self.mode in AIRBORNE_MODES and not self.fence_breach
                and not self.envelope.geofence.inside_flight(x[POS])):
            self.fence_breach = True
            self._flag("geofence")
            self._start_descent(f"geofence crossed at ({x[X]:.2f}, {x[Y]:.2f}, {x[Z]:.2f}) m",
                                t_s)

    @property
    def track_index(self) -> int:
        """The trajectory leg's index in :attr:`legs` (the log's ``leg`` value)."""
        return next(i for i, leg in enumerate(self.legs) if leg.name == "track")

    @property
    def tracking(self) -> bool:
        """On the mission's trajectory leg now (the next cycle flies it)."""
        return (self.mode == Mode.MISSION and not self.done
                and self.legs[self.leg_i].name == "track")

    def brake_and_hold(self, reason: str, flag: str = SEPARATION_GUARD) -> bool:
        """Stop the trajectory leg (``fly --swarm``'s separation guard): the transit
        controller brakes from the reference's position and velocity of this cycle
        (:func:`brake_trajectory`, peak ``g tan BRAKE_TILT_DEG``; the reference does not
        jump, and a glitch of the pose, which may be what tripped the guard, does not
        set the brake's course), then holds where it stopped until the trajectory leg
        would have ended, so that the landing still begins in its planned cycle.  A
        safety event (``flag`` names it); returns whether the vehicle was on its trajectory
        leg (nothing changes otherwise)."""
        if not self.tracking:
            return False
        t_s = self.k * self.dt_s
        x = self.estimator.state
        leg = self.legs[self.leg_i]
        left = max(leg.n_cycles - self.leg_j, 1)
        here = leg.ref[min(self.leg_j, leg.ref.shape[0] - 1)]
        accel = self.params.gravity_m_s2 * math.tan(math.radians(BRAKE_TILT_DEG))
        yaw = float(leg.traj.yaw(leg.traj.t_start_s + self.leg_j * self.dt_s)[0])
        tr = brake_trajectory(here[0], here[1], accel, yaw_rad=yaw)
        brake = _leg("brake", self.options.transit_controller, tr, 0.0, self.dt_s, self.config,
                     n_cycles=max(left, _span_cycles(tr, self.dt_s)),
                     controller=self._spare_transit())
        leg.n_cycles = self.leg_j  # the trajectory leg ends here
        self.legs.insert(self.leg_i + 1, brake)
        self._flag(flag)
        p = here[0]
        self._event(t_s, f"{reason}: brake from ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m at "
                         f"{float(np.linalg.norm(here[1])):.2f} m/s, then hold (the vehicle "
                         f"at ({x[X]:.2f}, {x[Y]:.2f}, {x[Z]:.2f}) m)")
        self.leg_i, self.leg_j = self.leg_i + 1, 0
        return True

    def _spare_transit(self):
        """A transit tracker made before the flight (a descent or a brake starts inside a
        control period), or a new one once those are used."""
        if self._spares:
            return self._spares.pop()
        return make_controller(self.options.transit_controller, model_params=self.params)

    def land_now(self, reason: str, flag: str) -> None:
        """Leave the mission now (``fly --swarm``, another vehicle left its own): on the
        ground, motors off; airborne before or after the trajectory, a controlled descent
        from where the vehicle is; on the trajectory, :meth:`brake_and_hold`."""
        if self.done or self.mode == Mode.STOP:
            return
        if self.tracking:
            self.brake_and_hold(reason, flag)
            return
        self._flag(flag)
        if self.mode == Mode.UNLOCK:
            self._start_stop(reason, self.k * self.dt_s)
        elif self.mode == Mode.MISSION:
            self._start_descent(reason, self.k * self.dt_s)

    def abort(self, reason: str) -> None:
        """Motors off now (``fly --swarm``'s ready check, before any take-off)."""
        self._flag("not ready")
        if self.mode != Mode.STOP:
            self._start_stop(reason, self.k * self.dt_s)

    def link_lost(self, reason: str) -> None:
        """The link reported a loss: the loop ends (the vehicle's watchdog acts)."""
        self._flag("link lost")
        self._event(self.k * self.dt_s, f"link lost ({reason}); the vehicle's watchdog levels "
                                        "it off after 0.5 s and stops its motors after 2 s")
        self.done = True

    def log_full(self) -> None:
        """The log has no room left: the loop ends."""
        self._flag("log full")
        self.done = True

    # ---- transitions
    def _start_descent(self, reason: str, t_s: float) -> None:
        pos = self.estimator.state[POS].copy()
        target = np.array([pos[0], pos[1], self.ground_m[2] - LAND_BELOW_M])
        self.descent = _leg("descent", self.options.transit_controller,
                            min_jerk(pos, target, self.envelope.descent_speed_m_s,
                                     yaw_rad=float(self.estimator.state[PSI])),
                            LAND_SETTLE_S, self.dt_s, self.config,
                            controller=self._spare_transit())
        self.leg_j, self.mode = 0, Mode.DESCENT
        self._event(t_s, f"{reason}: controlled descent from "
                         f"({pos[0]:.2f}, {pos[1]:.2f}, {pos[2]:.2f}) m")

    def _start_blind(self, reason: str, t_s: float, pose_age_s: float = 0.0) -> None:
        x = self.estimator.state
        self.blind = b = BlindDescent.plan(
            self.k, x, float(self.ground_m[2]), self.hover_force_n, self.dt_s,
            envelope=self.envelope, flight=(self.params, self.firmware, self._attitude_lag_s,
                                            pose_age_s, self._last_attitude_rad))
        self.mode = Mode.BLIND
        brake = (f", braking {b.brake_speed_m_s:.2f} m/s for {b.brake_s:.2f} s"
                 if b.brake_s > 0 else "")
        self._event(t_s, f"{reason}: blind descent{brake}, motors off in {b.total_s:.1f} s")

    def _start_stop(self, reason: str | None, t_s: float) -> None:
        self.mode, self.stop_left = Mode.STOP, self.n_stop
        if reason:
            self._event(t_s, f"{reason}: motors off")

    # ---- command
    def _command(self, x, t_s: float) -> tuple[np.ndarray, np.ndarray | None]:
        """This cycle's setpoint ``(4,)`` before the envelope, and the reference sample
        flown (``None`` without one)."""
        ref = None
        if self.mode == Mode.UNLOCK:
            sp = np.zeros(4)
            if self.k + 1 >= self.n_unlock:
                self.mode = Mode.MISSION
                self._event(t_s, "unlocked; take-off")
        elif self.mode in AIRBORNE_MODES:
            sp, ref = self._fly_leg(x, t_s)
        else:
            sp = np.zeros(4)
        if self.mode == Mode.BLIND:
            sp = self._blind_setpoint(t_s)
        if self.mode == Mode.STOP:
            sp = np.zeros(4)
        return sp, ref

    def _fly_leg(self, x, t_s: float) -> tuple[np.ndarray, np.ndarray | None]:
        leg = self._current_leg(x, t_s)
        if leg is None:
            return np.zeros(4), None
        if leg.live is not None:
            self._replan(leg, x)
        ref = leg.ref[self.leg_j]
        tr, t_leg = leg.traj, self.leg_j * self.dt_s
        yaw = tr.yaw(tr.t_start_s + t_leg)
        turning = (tr.yaw(tr.t_start_s + t_leg, 1), np.array([True])) if tr.turns else ()
        r = Reference.from_samples(t_leg, ref[None], yaw, None, *turning)
        self.ref_yaw_rad = float(yaw[0])
        sp = np.asarray(leg.controller(x[None, :].copy(), r), dtype=float)[0].copy()
        if leg.name in LANDING_LEGS and self._touched_down(ref, x):
            self.completed = self.mode == Mode.MISSION
            self._event(t_s, "touch-down")
            self._start_stop(None, t_s)
            sp = np.zeros(4)
        self.leg_j += 1
        return sp, ref

    def _replan(self, leg: Leg, x) -> None:
        """A live leg's cycle: its planner senses and re-plans from the estimated state,
        the reference of this cycle is the new trajectory's (it changes only ahead of
        now: no jump), and the leg lasts to the new trajectory's end."""
        planner = leg.live
        t_traj = planner.trajectory.t_start_s + self.leg_j * self.dt_s
        planner.update(t_traj, x[POS][:2], x[VEL][:2])
        tr = leg.traj = planner.trajectory
        leg.ref[self.leg_j] = tr.evaluate_all(t_traj)[0]
        leg.n_cycles = min(leg.ref.shape[0], _span_cycles(tr, self.dt_s) + leg.extra_cycles)
        if self.leg_j + 1 < leg.ref.shape[0]:  # the rows ahead hold the newest plan
            leg.ref[self.leg_j + 1] = tr.evaluate_all(t_traj + self.dt_s)[0]

    def _current_leg(self, x, t_s: float) -> Leg | None:
        """The leg this cycle flies: the current one; the next one when it is done; or
        ``None`` after the last (the mission is complete, or the descent timed out:
        motors off)."""
        leg = self.legs[self.leg_i] if self.mode == Mode.MISSION else self.descent
        if self.leg_j < leg.n_cycles:
            return leg
        if self.mode == Mode.MISSION and self.leg_i + 1 < len(self.legs):
            return self._next_leg(x, t_s)
        self.completed = self.mode == Mode.MISSION
        self._start_stop(None if self.completed else "descent timed out", t_s)
        return None

    def _next_leg(self, x, t_s: float) -> Leg:
        self.leg_i, self.leg_j = self.leg_i + 1, 0
        leg = self.legs[self.leg_i]
        if leg.name == "land":  # from where the vehicle is, not where it should be
            target = leg.ref[-1, 0].copy()
            if self.legs[self.leg_i - 1].name == "brake":  # stopped short: straight down
                target[:2] = x[POS][:2]
            leg = self.legs[self.leg_i] = _leg(
                "land", leg.controller_name,
                min_jerk(x[POS], target, self.options.transit_speed_m_s,
                         yaw_rad=leg.traj.yaw_rad), LAND_SETTLE_S,
                self.dt_s, self.config, controller=leg.controller)  # never stepped yet
        self._event(t_s, f"{leg.name} ({leg.controller_name})")
        return leg

    def _touched_down(self, ref, x) -> bool:
        """Both the reference and the measured height within LANDED_HEIGHT_M of the floor."""
        floor = self.ground_m[2]
        return ref[0, 2] - floor < LANDED_HEIGHT_M and x[Z] - floor < LANDED_HEIGHT_M

    def _blind_setpoint(self, t_s: float) -> np.ndarray:
        b = self.blind
        j = self.k - b.k0
        if j >= b.n_cycles:
            self._start_stop("blind descent finished", t_s)
            return np.zeros(4)
        return b.setpoint(j)

    # ---- envelope
    def _limit(self, sp: np.ndarray, t_s: float) -> np.ndarray:
        """A non-finite setpoint stops the motors; roll and pitch each clipped to
        ``max_tilt_deg``, the yaw rate to ``max_yawrate_deg_s``, thrust to
        ``0..max_thrust_pwm``."""
        env = self.envelope
        if not np.all(np.isfinite(sp)):
            if self.mode != Mode.STOP:
                self._flag("non-finite setpoint")
                self._start_stop("non-finite setpoint", t_s)
            sp = np.zeros(4)
        sp[_SP_TILT] = np.clip(sp[_SP_TILT], -env.max_tilt_deg, env.max_tilt_deg)
        sp[_SP_YAWRATE] = min(max(sp[_SP_YAWRATE], -env.max_yawrate_deg_s), env.max_yawrate_deg_s)
        sp[_SP_THRUST] = min(max(sp[_SP_THRUST], 0.0), env.max_thrust_pwm)
        return sp

    def _track_hover_force(self, sp: np.ndarray, ref, x) -> None:
        """The recent hover force (module docstring), which a blind descent starts from."""
        # hovering only (the hold legs, near level): in fast flight and at a leg's start
        # the commands lead the motors (a tracker's first thrust at the trajectory's start,
        # 1.2 m g, moved the estimate 0.4 % up: 0.2 m/s of climb after 4 s blind)
        if (self.mode == Mode.MISSION and sp[_SP_THRUST] > 0 and ref is not None
                and self.legs[self.leg_i].name == "hold"
                and float(np.linalg.norm(ref[_REF_ACC])) < SETTLED_ACC_M_S2
                and abs(x[VZ]) < SETTLED_SPEED_M_S and tilt_rad(x) < self._hover_tilt_rad
                and x[Z] - self.ground_m[2] > AIRBORNE_M):
            p, dt = self.params, self.dt_s
            f_v = (float(setpoint_to_thrust(sp[_SP_THRUST], p, self.firmware))
                   * math.cos(x[PHI]) * math.cos(x[THETA]))
            f = self.hover_force_n + (dt / (HOVER_EMA_S + dt)) * (f_v - self.hover_force_n)
            self.hover_force_n = min(max(f, HOVER_RANGE[0] * p.weight_n),
                                     HOVER_RANGE[1] * p.weight_n)

    # ---- the end
    def finish(self, link_lost: bool) -> None:
        """The closing event (after the last cycle)."""
        t_s = self.k * self.dt_s
        if link_lost:
            self._event(t_s, "mission ended (link lost: the motors are the vehicle's "
                             "watchdog's now)")
        else:
            self._event(t_s, "motors stopped; mission " + (
                "complete" if self.succeeded else f"ended ({self.safety_event or 'incomplete'})"))

    def result(self, log: dict, *, setpoints_sent: int, missed_frames: int,
               resyncs: int) -> FlightResult:
        """The flight's metrics document (``track``'s, plus the outcome and the loop's
        timing) from its log (:meth:`FlightLog.as_dict`)."""
        track_i = self.track_index
        metrics = flight_metrics(log, self.legs[track_i], track_i, self.controller_name,
                                 self.dt_s)
        metrics.update({
            "crashed": bool(self.crashed), "out_of_bounds": bool(self.fence_breach),
            "completed": bool(self.succeeded), "safety_event": self.safety_event,
            "dry_run": bool(self.options.dry_run), "setpoints_sent": int(setpoints_sent),
            "vehicle": self.options.vehicle.value,
            "firmware": self.firmware.name.value,
            "loop": {"rate_hz": self.config.control_hz, "cycles": int(log["t_s"].shape[0]),
                     "period_ms": _stats_ms(np.diff(log["cycle_s"])),
                     "pose_age_ms": _stats_ms(log["pose_age_s"][log["fresh"]]),
                     "pose_to_setpoint_ms": _stats_ms(log["latency_s"][log["fresh"]]),
                     "missed_frames": int(missed_frames), "resyncs": int(resyncs)},
        })
        return FlightResult(metrics, log, self.events, bool(self.succeeded), self.safety_event,
                            tuple(leg.name for leg in self.legs))


class SlotClock:
    """The cycle clock (module docstring): cycle ``k``'s slot ``t0 + k dt``, its pose
    window, the phase lock onto the pose stream and the re-anchoring after a stall.
    Times are on the poses' ``recv_s`` clock."""

    def __init__(self, first_recv_s: float, dt_s: float):
        self.dt_s = dt_s
        self.t0_s = first_recv_s + dt_s  # cycle 0 takes the next pose; poses arrive mid-window
        self.missed = 0  # cycles without a new pose
        self.resyncs = 0  # cycles so late that the clock re-anchored

    def slot_s(self, k: int) -> float:
        return self.t0_s + k * self.dt_s

    def window_open_s(self, slot_s: float) -> float:
        return slot_s - WINDOW_EARLY * self.dt_s

    def window_close_s(self, slot_s: float) -> float:
        return slot_s + WINDOW_LATE * self.dt_s

    def update(self, k: int, slot_s: float, recv_s: float | None, cycle_s: float) -> None:
        """Cycle ``k`` (slot ``slot_s``) started at ``cycle_s`` with a pose that arrived at
        ``recv_s`` (``None``: no new pose)."""
        dt = self.dt_s
        if recv_s is not None:
            self.t0_s += max(-PLL_STEP * dt, min(PLL_STEP * dt, PLL_GAIN * (recv_s - slot_s)))
        else:
            self.missed += 1
        if cycle_s - slot_s > RESYNC_PERIODS * dt:
            self.resyncs += 1
            self.t0_s = cycle_s - k * dt


class FlightLog:
    """The per-cycle flight log, preallocated for ``capacity`` cycles (nothing is
    allocated in flight); :meth:`as_dict` gives the rows written so far."""

    COLUMNS = ("t_s", "x", "ref", "ref_yaw", "setpoint", "mode", "leg", "cycle_s",
               "pose_age_s", "latency_s", "control_s", "flags", "fresh")

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.n = 0
        self.t_s = np.full(capacity, np.nan)
        self.x = np.full((capacity, N_STATE), np.nan)
        self.ref = np.full((capacity, 2, 3), np.nan)  # reference position and velocity
        self.ref_yaw = np.full(capacity, np.nan)  # reference yaw [rad] (NaN: none)
        self.setpoint = np.zeros((capacity, N_SETPOINT))  # as sent
        self.mode = np.zeros(capacity, dtype=np.int8)
        self.leg = np.full(capacity, -1, dtype=np.int16)
        self.cycle_s = np.zeros(capacity)  # the cycle's start
        self.pose_age_s = np.zeros(capacity)  # the newest pose's age at the start
        self.latency_s = np.zeros(capacity)  # from the newest pose's arrival to the send
        self.control_s = np.zeros(capacity)
        self.flags = np.zeros(capacity, dtype=np.int32)
        self.fresh = np.zeros(capacity, dtype=bool)

    @property
    def full(self) -> bool:
        return self.n >= self.capacity

    def record(self, c: Cycle, cycle_s: float, sent_s: float) -> None:
        """One cycle, started at ``cycle_s``, its setpoint sent at ``sent_s``."""
        n = self.n
        self.t_s[n] = c.t_s
        self.x[n] = c.state
        if c.ref is not None:
            self.ref[n] = c.ref[0:2]
        self.ref_yaw[n] = c.ref_yaw_rad
        self.setpoint[n] = (c.roll_deg, c.pitch_deg, c.yawrate_deg_s, c.thrust_pwm)
        self.mode[n] = c.mode
        self.leg[n] = c.leg
        self.cycle_s[n] = cycle_s
        self.pose_age_s[n] = cycle_s - c.pose_recv_s
        self.latency_s[n] = sent_s - c.pose_recv_s
        self.control_s[n] = c.control_s
        self.flags[n] = c.flags
        self.fresh[n] = c.fresh
        self.n += 1

    def as_dict(self) -> dict:
        return {name: getattr(self, name)[:self.n] for name in self.COLUMNS}


def _stats_ms(a) -> dict:
    a = np.asarray(a, dtype=float) * 1e3
    if a.size == 0:
        return {"median": 0.0, "p99": 0.0, "max": 0.0}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "max": float(np.max(a))}


def fly(link, source, traj, controller: str, envelope: SafetyEnvelope | None = None,  # noqa: PLR0913
        options: FlightOptions | None = None, *, first_pose: PoseSample,
        stop_requests=None, on_event=None, clock=time.perf_counter,
        sleep=time.sleep, planner=None) -> FlightResult:
    """Fly ``traj`` with ``controller`` (see the module docstring).

    ``link`` sends setpoints (:class:`CflibLink`), ``source`` gives poses
    (:class:`SitlPoseSource`, :class:`MocapPoseSource`), ``first_pose`` is what
    ``source.open`` returned.  ``stop_requests()`` returns how many stop
    requests (Ctrl-C) have come; ``on_event(t_s, text)`` reports events.
    ``clock`` and ``sleep`` are the wall clock the poses' ``recv_s`` use and its wait.
    ``planner``: the trajectory is re-planned on line (``fly --avoid``; ``traj`` is its
    first reference, ``planner.trajectory``).
    """
    loop = FlightLoop(traj, controller, envelope, options, first_pose=first_pose,
                      on_event=on_event, clock=clock, planner=planner)
    fresh = source.wait(loop.last_seq, clock() + 10 * loop.envelope.pose_timeout_s)
    if fresh is None:
        raise FlyError(f"no pose from {source.name} after the set-up")
    loop.take_pose(fresh)
    slots = SlotClock(fresh.recv_s, loop.dt_s)
    log = FlightLog(loop.n_max)
    while not log.full:
        slot_s = slots.slot_s(loop.k)
        wait_s = slots.window_open_s(slot_s) - clock()
        if wait_s > 0:
            sleep(wait_s)
        sample = source.wait(loop.last_seq, slots.window_close_s(slot_s))
        t_cycle = clock()
        slots.update(loop.k, slot_s, None if sample is None else sample.recv_s, t_cycle)
        stops = stop_requests() if stop_requests is not None else 0
        if link.lost.is_set():
            loop.link_lost(link.lost_reason)
            break
        c = loop.step(sample, t_cycle, stops)
        link.send(c.roll_deg, c.pitch_deg, c.yawrate_deg_s, c.thrust_pwm)
        log.record(c, t_cycle, clock())
        if loop.done:
            break
    else:
        loop.log_full()
    loop.finish(link_lost=link.lost.is_set())
    return loop.result(log.as_dict(), setpoints_sent=link.sent, missed_frames=slots.missed,
                       resyncs=slots.resyncs)


def flight_metrics(log: dict, track_leg: Leg, track_index: int, controller: str,
                   dt: float) -> dict:
    """``track``'s metrics document over the trajectory's own span, from the
    measured state (pose, filtered velocity) against the reference."""
    traj = track_leg.traj
    n_span = math.floor(traj.duration_s / dt + 1e-9) + 1
    sel = np.flatnonzero(log["leg"] == track_index)[:n_span]
    ref_all = track_leg.ref[:sel.size]
    if sel.size:
        x = log["x"][sel]
        err = np.concatenate([ref_all[:, 0] - x[:, POS], ref_all[:, 1] - x[:, VEL]], axis=1)
        rms = np.sqrt(np.mean(err ** 2, axis=0)) * M_TO_CM
        pe = np.sqrt(np.sum(err[:, 0:3] ** 2, axis=1))
        max_err = float(np.max(pe)) * M_TO_CM
        ctrl = log["control_s"][sel] * 1e3
    else:  # the trajectory never started: no figures (null in JSON)
        rms = [None] * 6
        max_err = None
        ctrl = np.zeros(0)
    ref_full = track_leg.ref[:n_span]
    doc_rms = {k: None if v is None else float(v) for k, v in zip(RMS_KEYS, rms, strict=True)}
    doc_rms["pos_cm"] = None if max_err is None else float(np.sqrt(np.sum(np.square(rms[0:3]))))
    return {
        "controller": controller, "n_runs": 1, "rms": doc_rms,
        "max_pos_error_cm": max_err,
        "ref_peak_accel_m_s2": float(np.max(np.linalg.norm(ref_full[:, 2], axis=1))),
        "ref_peak_speed_m_s": float(np.max(np.linalg.norm(ref_full[:, 1], axis=1))),
        "control_ms": {"mean": float(ctrl.mean()) if ctrl.size else 0.0,
                       "p99": float(np.percentile(ctrl, 99)) if ctrl.size else 0.0},
        "samples": int(sel.size), "samples_expected": int(n_span),
    }


FLIGHT_LOG_EXTRA = ("leg", "phase")


def flight_recording(log: dict, legs, leg: str = "track") -> dict:
    """The rows of ``log`` in the mission leg named ``leg`` as a recording of one
    vehicle (``t_s`` from the leg's start, ``state`` ``(T, 1, 12)``, ``ref_pos_m`` and
    ``ref_vel_m_s`` ``(T, 1, 3)``), as :func:`agiletrack.experiments.figures.tracking_figure`
    draws; every row with ``leg=None`` (the whole flight, ``t_s`` as logged; no
    reference outside the mission: NaN)."""
    if leg is None:
        sel = np.arange(log["t_s"].shape[0])
    else:
        index = list(legs).index(leg) if leg in legs else -1
        sel = np.flatnonzero((log["leg"] == index) & (log["mode"] == Mode.MISSION))
    t = log["t_s"][sel]
    if leg is not None and t.size:
        t = t - t[0]
    return {"t_s": t, "state": log["x"][sel][:, None, :],
            "ref_pos_m": log["ref"][sel, 0][:, None, :],
            "ref_vel_m_s": log["ref"][sel, 1][:, None, :]}


def write_flight_log(log: dict, path, legs=()) -> None:
    """The flight log, one row per control cycle: ``track --log``'s columns (``t`` from
    the first setpoint; motor speeds are not measured off board: NaN), the reference
    flown (position, velocity, yaw: each leg's own, a yaw spline's along the trajectory;
    empty outside the mission), then the leg
    index and the phase: the leg's name in ``legs`` during the mission, else the mode
    (``unlock``, ``descent``, ``blind-descent``, ``stop``).  Written atomically."""
    import csv

    from agiletrack.core._io import atomic_path
    n = log["t_s"].shape[0]
    ref = log["ref"].reshape(n, 6)
    table = np.column_stack([log["t_s"], log["x"], np.full((n, 4), np.nan), log["setpoint"],
                             ref, log["ref_yaw"]])
    with atomic_path(path, ".csv") as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(LOG_COLUMNS + REF_LOG_COLUMNS + FLIGHT_LOG_EXTRA)
        for k in range(n):
            mode, leg = Mode(int(log["mode"][k])), int(log["leg"][k])
            phase = legs[leg] if mode is Mode.MISSION and 0 <= leg < len(legs) else mode.label
            w.writerow([("" if np.isnan(v) else f"{v:.9g}") for v in table[k]] + [leg, phase])


def parse_mocap(text: str) -> tuple[str, str]:
    kind, sep, host = text.partition(":")
    if not sep or not kind or not host:
        raise FlyError(f"--mocap: expected TYPE:HOST (e.g. vicon:192.168.1.10), got {text!r}")
    return kind.lower(), host


def check_uri(uri: str) -> None:
    """A ``udp://HOST:PORT`` URI with a port in 1..65535 (cflib and the sitl's pose
    stream take it unchecked); other schemes are cflib's to judge."""
    u = urlparse(uri)
    if u.scheme != "udp":
        return
    try:
        port = u.port
    except ValueError:
        port = None
    if not u.hostname or port is None or not 0 < port <= 65535:
        raise FlyError(f"--uri {uri}: expected udp://HOST:PORT with a port in 1..65535")


def sitl_pose_address(uri: str) -> tuple[str, int]:
    """The pose stream of the virtual Crazyflie behind a ``udp://HOST:PORT`` URI."""
    u = urlparse(uri)
    if u.scheme != "udp":
        raise FlyError(f"--uri {uri}: the virtual vehicle's pose stream needs a udp://HOST:PORT "
                       "URI; for a radio URI give --mocap TYPE:HOST --body NAME")
    check_uri(uri)
    return u.hostname, u.port + POSE_PORT_OFFSET
