"""Off-board flight: an agiletrack tracker flying a Crazyflie through cflib.

The loop (thesis §3.1.3, §3.2.1): motion capture gives the pose at 100 Hz, the
tracker computes the radio setpoint off board, cflib's
``commander.send_setpoint(roll_deg, pitch_deg, yawrate_deg_s, thrust)`` sends
it (values exactly as the trackers output them, see
:mod:`agiletrack.core.firmware`), and the firmware's attitude stack flies it.

Mission: unlock (zero-thrust setpoints), take off vertically to the height of
the trajectory's first point, move to that point, hold there (the chosen controller, freshly reset, so
that the vehicle settles to that controller's own hover and no integral wound
up in the climb carries over), fly the trajectory (the chosen controller reset
again at its start),
hold at its end, land straight down from where the vehicle is, stop the
motors on touch-down (both the reference and the measured height within
:data:`LANDED_HEIGHT_M` of the floor; the reference waits below the floor for
at most :data:`LAND_SETTLE_S`).  Take-off, move and
landing are minimum-jerk legs (degree-5 B-splines, control points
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
touch-down.  Blind descent (no pose): level attitude, thrust from the recent
hover thrust (the commanded vertical force, low-passed over the cycles where
the vehicle is airborne and neither climbing nor commanded to, kept within
0.8..1.25 of the model's ``m g``, which it starts from), accelerating at
``a`` = :data:`BLIND_ACCEL_M_S2` from the last measured climb rate ``w`` to
``-v`` (``v = descent_speed_m_s``), then constant; motors off after
``t_a + h_a / v + BLIND_SETTLE_S``, ``t_a = |w + v| / a`` and ``h_a`` the height
after it, from the last measured height ``h`` (hovering at 1 m: 4.5 s with the
defaults; climbing at 1 m/s at 1 m: 7.2 s).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from agiletrack.control.base import Reference
from agiletrack.core.errors import ConfigError
from agiletrack.core.params import CRAZYFLIE
from agiletrack.core.sim import SimConfig

VELOCITY_TAU_S = 0.0
WINDOW_EARLY = 0.9  # a cycle's pose window opens this many periods before its slot ...
WINDOW_LATE = 0.5  # ... and closes this many after it
PLL_GAIN = 0.5  # the slot grid moves this fraction of a fresh pose's offset toward it ...
PLL_STEP = 0.1  # ... by at most this many periods per cycle (phase only: 100 Hz on average)
TRANSIT_MIN_S = 1.5
LAND_BELOW_M = 0.02  # landing leg ends this far below the floor: a soft touch-down
LANDED_HEIGHT_M = 0.03  # motors off once both the reference and the vehicle are this low
LAND_SETTLE_S = 3.0  # the landing reference holds below the floor this long at most
UNLOCK_S = 0.3
STOP_S = 0.1
BLIND_ACCEL_M_S2 = 1.0
BLIND_SETTLE_S = 1.0
HOVER_EMA_S = 0.5  # hover thrust: low-pass of the commanded vertical force ...
SETTLED_ACC_M_S2 = 0.2  # ... while the reference's vertical acceleration ...
SETTLED_SPEED_M_S = 0.05  # ... and the measured climb rate are this small, airborne ...
AIRBORNE_M = 0.1  # ... this high above the floor (before any such cycle: m g) ...
HOVER_RANGE = (0.8, 1.25)  # ... and within this range of m g
RESYNC_PERIODS = 3  # a cycle later than this re-anchors the clock
MARGIN_S = 30.0  # log space beyond the planned mission (descents, stops)

(MODE_UNLOCK, MODE_MISSION, MODE_DESCENT, MODE_BLIND, MODE_STOP) = range(5)
MODE_NAMES = ("unlock", "mission", "descent", "blind-descent", "stop")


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


@dataclass(frozen=True)
class SafetyEnvelope:
    """Always-on limits (module docstring).  Defaults: the thesis's flight box
    (0..4, 0..4, 0..2 m), 45° roll and pitch (the trackers' own clip), thrust
    60000 (the firmware's ``MAX_THRUST``), 0.1 s pose timeout (10 frames), 70°
    trip tilt, 0.3 m/s descent."""

    geofence: Geofence = field(default_factory=Geofence)
    max_tilt_deg: float = 45.0
    max_thrust_pwm: float = 60000.0
    pose_timeout_s: float = 0.1
    trip_tilt_deg: float = 70.0
    descent_speed_m_s: float = 0.3

    def __post_init__(self) -> None:
        for name in ("max_tilt_deg", "max_thrust_pwm", "pose_timeout_s", "trip_tilt_deg",
                     "descent_speed_m_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise FlyError(f"--{name.replace('_', '-')}: must be a positive number, got {v}")
        if self.max_thrust_pwm > CRAZYFLIE.pwm_max:
            raise FlyError(f"--max-thrust-pwm: at most {CRAZYFLIE.pwm_max:.0f}, "
                           f"got {self.max_thrust_pwm}")


@dataclass(frozen=True)
class FlightOptions:
    hold_s: float = 2.0
    transit_speed_m_s: float = 0.75  # peak speed of take-off, move and landing legs
    transit_controller: str = "lqi"
    velocity_tau_s: float = VELOCITY_TAU_S
    dry_run: bool = False


# ---------------------------------------------------------------- pose
@dataclass(frozen=True)
class PoseSample:
    seq: int
    t_s: float  # the source's time stamp [s]
    pos_m: np.ndarray
    quat_wxyz: np.ndarray
    recv_s: float  # time.perf_counter() at arrival
    flags: int = 0


class SitlPoseSource:
    """The virtual Crazyflie's pose stream (see :mod:`agiletrack.hardware.sitl`)."""

    def __init__(self, host: str, port: int):
        import socket
        self.host, self.port = host, port
        self.name = f"the pose stream at {host}:{port}"
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.connect((host, port))
        self._sock.setblocking(False)
        self._latest: PoseSample | None = None

    def open(self, timeout_s: float) -> PoseSample:
        from agiletrack.hardware.protocol import POSE_SUBSCRIBE
        until = time.perf_counter() + timeout_s
        last_sub = -1.0
        while time.perf_counter() < until:
            if time.perf_counter() - last_sub > 0.2:
                try:
                    self._sock.send(POSE_SUBSCRIBE)
                except OSError:
                    pass
                last_sub = time.perf_counter()
            s = self.wait(-1, min(until, time.perf_counter() + 0.05))
            if s is not None:
                return s
        raise FlyError(f"no pose from {self.name} within {timeout_s:g} s "
                       "(is `agiletrack sitl` running on that port?)")

    def _drain(self) -> None:
        from agiletrack.hardware.protocol import unpack_pose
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
        import select
        while True:
            self._drain()
            if self._latest is not None and self._latest.seq > after_seq:
                return self._latest
            remaining = until_s - time.perf_counter()
            if remaining <= 0:
                return None
            try:
                select.select([self._sock], [], [], remaining)
            except InterruptedError:
                pass

    def close(self) -> None:
        from agiletrack.hardware.protocol import POSE_UNSUBSCRIBE
        try:
            self._sock.send(POSE_UNSUBSCRIBE)
        except OSError:
            pass
        self._sock.close()


class MocapPoseSource:
    """A rigid body from the ``motioncapture`` package (VICON, OptiTrack,
    Qualisys, ... as that package names them), read by a background thread.
    The motion-capture frame must be z-up, x and y as the flight's NWU frame,
    metres.  Time stamps are the arrival times."""

    def __init__(self, kind: str, host: str, body: str):
        self.kind, self.host, self.body = kind, host, body
        self.name = f"{kind} motion capture at {host}"
        self._cond = threading.Condition()
        self._latest: PoseSample | None = None
        self._seen: set[str] = set()
        self._error: str | None = None
        self._frames = 0
        self._stop = False
        self._seq = 0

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
                rb = bodies.get(self.body)
                if rb is not None:
                    q = rb.rotation
                    pos = np.array(rb.position, dtype=float)
                    quat = np.array([q.w, q.x, q.y, q.z], dtype=float)
                    if np.all(np.isfinite(pos)) and np.all(np.isfinite(quat)):
                        self._seq += 1
                        self._latest = PoseSample(self._seq, now, pos, quat, now)
                self._cond.notify_all()

    def open(self, timeout_s: float) -> PoseSample:
        try:
            import motioncapture  # noqa: F401
        except ImportError:
            raise FlyError("--mocap needs the motioncapture package: "
                           "pip install 'agiletrack[fly]'") from None
        self._thread = threading.Thread(target=self._run, name="mocap", daemon=True)
        self._thread.start()
        until = time.perf_counter() + timeout_s
        with self._cond:
            while self._latest is None and self._error is None:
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
            if self._latest is None:
                self._stop = True
                if self._frames == 0:
                    raise FlyError(f"--mocap: no frames from {self.name} within {timeout_s:g} s")
                seen = ", ".join(sorted(self._seen)) or "none"
                raise FlyError(f"--body: rigid body {self.body!r} is not in the frames of "
                               f"{self.name} (bodies seen: {seen})")
            return self._latest

    def wait(self, after_seq: int, until_s: float) -> PoseSample | None:
        with self._cond:
            while self._latest is None or self._latest.seq <= after_seq:
                remaining = until_s - time.perf_counter()
                if remaining <= 0 or self._error is not None:
                    return None
                self._cond.wait(remaining)
            return self._latest

    def close(self) -> None:
        """Stop the reader; it must leave the C++ library before the interpreter exits."""
        self._stop = True
        th = getattr(self, "_thread", None)
        if th is not None:
            th.join(timeout=2.0)


class PoseEstimator:
    """Full state ``(12,)`` from poses (module docstring: the velocity filter)."""

    def __init__(self, tau_s: float = VELOCITY_TAU_S, order: int = 2):
        if not (math.isfinite(tau_s) and tau_s >= 0):
            raise FlyError(f"--velocity-tau-s: must be >= 0, got {tau_s}")
        self.tau_s = tau_s
        self.order = order
        self._prev = None
        self.state = np.zeros(12)
        self._t: float | None = None
        self._euler_rate = np.zeros(3)

    def update(self, t_s: float, pos_m, quat_wxyz) -> None:
        from agiletrack.hardware.protocol import quat_to_euler
        e = quat_to_euler(np.asarray(quat_wxyz, dtype=float))
        s = self.state
        if self._t is None:
            s[0:3] = pos_m
            s[6:9] = e
            self._t = t_s
            return
        dt = t_s - self._t
        if dt <= 0:
            return
        e[2] = s[8] + math.remainder(e[2] - s[8], 2 * math.pi)  # continuous yaw
        a = dt / (self.tau_s + dt)
        pos = np.asarray(pos_m, dtype=float)
        if self._prev is not None and self.order == 2:
            # second-order backward difference on (possibly uneven) stamps: exact for
            # constant acceleration, no lag
            t2, p2, e2 = self._prev
            h1, h2 = dt, self._t - t2
            c0 = (2 * h1 + h2) / (h1 * (h1 + h2))
            c1 = (h1 + h2) / (h1 * h2)
            c2 = h1 / (h2 * (h1 + h2))
            raw = c0 * pos - c1 * s[0:3] + c2 * p2
            raw_e = c0 * e - c1 * s[6:9] + c2 * e2
        else:
            raw = (pos - s[0:3]) / dt
            raw_e = (e - s[6:9]) / dt
        s[3:6] += a * (raw - s[3:6])
        self._euler_rate += a * (raw_e - self._euler_rate)
        self._prev = (self._t, s[0:3].copy(), s[6:9].copy())
        s[0:3] = pos
        s[6:9] = e
        phi, theta = e[0], e[1]
        dphi, dtheta, dpsi = self._euler_rate
        s[9] = dphi - dpsi * math.sin(theta)
        s[10] = dtheta * math.cos(phi) + dpsi * math.cos(theta) * math.sin(phi)
        s[11] = -dtheta * math.sin(phi) + dpsi * math.cos(theta) * math.cos(phi)
        self._t = t_s


# ---------------------------------------------------------------- link
class CflibLink:
    """cflib's ``Crazyflie`` on one URI: connect with a time-out, send setpoints,
    notice a lost link."""

    def __init__(self, uri: str):
        self.uri = uri
        self.lost = threading.Event()
        self.lost_reason = ""
        self.cf = None
        self.sent = 0

    def open(self, timeout_s: float) -> None:
        import logging
        try:
            import cflib.crtp
            from cflib.crazyflie import Crazyflie
        except ImportError:
            raise FlyError("fly needs the cflib package: pip install 'agiletrack[fly]'") from None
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
            raise FlyError(f"--uri {self.uri}: no answer within {timeout_s:g} s "
                           "(vehicle on? radio or address right?)")
        if failure:
            reason = failure[0]
            if "refused" in "".join(failure).lower() or "Error communicating" in reason:
                reason = "nothing answers there (connection refused)"
            raise FlyError(f"--uri {self.uri}: cannot connect: {reason}")
        self.cf = cf

    def send(self, roll_deg: float, pitch_deg: float, yawrate_deg_s: float,
             thrust_pwm: int) -> None:
        if self.cf is not None and not self.lost.is_set():
            self.cf.commander.send_setpoint(roll_deg, pitch_deg, yawrate_deg_s, thrust_pwm)
            self.sent += 1

    def close(self) -> None:
        if self.cf is not None:
            cf, self.cf = self.cf, None
            if not self.lost.is_set():
                cf.commander.send_stop_setpoint()
            cf.close_link()


# ---------------------------------------------------------------- mission
@dataclass
class Leg:
    name: str
    controller_name: str
    traj: object
    n_cycles: int
    ref: np.ndarray  # (n_cycles, 5, 3)
    controller: object = None


def min_jerk(a_m, b_m, peak_speed_m_s: float, t0_s: float = 0.0):
    """Degree-5 B-spline from ``a`` to ``b`` at rest at both ends, control points
    ``[a, a, a, b, b, b]`` (the minimum-jerk profile), duration
    ``1.875 |b - a| / peak_speed`` but at least :data:`TRANSIT_MIN_S`."""
    from agiletrack.reference.trajectory import Trajectory
    a = np.asarray(a_m, dtype=float)
    b = np.asarray(b_m, dtype=float)
    d = float(np.linalg.norm(b - a))
    T = max(TRANSIT_MIN_S, 1.875 * d / peak_speed_m_s)
    return Trajectory([t0_s] * 6 + [t0_s + T] * 6, [a, a, a, b, b, b], source="<leg>")


def hold_at(pos_m, duration_s: float):
    """A constant trajectory at ``pos_m`` for ``duration_s``."""
    from agiletrack.reference.trajectory import Trajectory
    p = np.asarray(pos_m, dtype=float)
    return Trajectory([0.0] * 6 + [duration_s] * 6, [p] * 6, source="<hold>")


def _leg(name, controller_name, traj, extra_s, dt, config) -> Leg:
    from agiletrack.control import make_controller
    n = math.floor(traj.duration_s / dt + 1e-9) + 1 + round(extra_s / dt)
    ref = traj.evaluate_all(traj.t_start_s + np.arange(n) * dt)
    ctrl = make_controller(controller_name)
    ctrl.reset(1, config, [traj])
    return Leg(name, controller_name, traj, n, ref, ctrl)


def plan_mission(ground_m, traj, controller: str, options: FlightOptions, config) -> list[Leg]:
    """Take-off, move, trajectory, landing legs (module docstring)."""
    dt = config.control_dt_s
    g = np.asarray(ground_m, dtype=float)
    start = traj.evaluate(traj.t_start_s, 0)[0]
    end = traj.evaluate(traj.t_end_s, 0)[0]
    v = options.transit_speed_m_s
    above = np.array([g[0], g[1], start[2]])
    legs = [_leg("takeoff", options.transit_controller, min_jerk(g, above, v), 0.0, dt, config)]
    if np.linalg.norm(start - above) > 0.01:
        legs.append(_leg("move", options.transit_controller, min_jerk(above, start, v), 0.0, dt,
                         config))
    if options.hold_s > 0:  # settle, with no integral wound up in the climb
        legs.append(_leg("hold", controller, hold_at(start, options.hold_s), 0.0, dt, config))
    legs.append(_leg("track", controller, traj, options.hold_s, dt, config))
    land = np.array([end[0], end[1], g[2] - LAND_BELOW_M])
    legs.append(_leg("land", options.transit_controller, min_jerk(end, land, v),
                     LAND_SETTLE_S, dt, config))
    return legs


def check_trajectory_in_fence(traj, fence: Geofence, dt_s: float) -> None:
    t = np.arange(traj.t_start_s, traj.t_end_s + dt_s / 2, dt_s)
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


def _stats_ms(a) -> dict:
    a = np.asarray(a, dtype=float) * 1e3
    if a.size == 0:
        return {"median": 0.0, "p99": 0.0, "max": 0.0}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "max": float(np.max(a))}


def fly(link, source, traj, controller: str, envelope: SafetyEnvelope | None = None,
        options: FlightOptions | None = None, *, first_pose: PoseSample,
        stop_requests=None, on_event=None) -> FlightResult:
    """Fly ``traj`` with ``controller`` (see the module docstring).

    ``link`` sends setpoints (:class:`CflibLink`), ``source`` gives poses
    (:class:`SitlPoseSource`, :class:`MocapPoseSource`), ``first_pose`` is what
    ``source.open`` returned.  ``stop_requests()`` returns how many stop
    requests (Ctrl-C) have come; ``on_event(t_s, text)`` reports events.
    """
    from agiletrack.core.setpoints import pwm_to_thrust, thrust_to_pwm
    env = envelope if envelope is not None else SafetyEnvelope()
    opt = options if options is not None else FlightOptions()
    config = SimConfig()
    dt = config.control_dt_s
    p = CRAZYFLIE
    if not env.geofence.inside_flight(first_pose.pos_m):
        x = first_pose.pos_m
        raise FlyError(f"the vehicle at ({x[0]:.2f}, {x[1]:.2f}, {x[2]:.2f}) m is outside the "
                       f"geofence {list(env.geofence.lo_m)}..{list(env.geofence.hi_m)} m")
    est = PoseEstimator(opt.velocity_tau_s)
    est.update(first_pose.t_s, first_pose.pos_m, first_pose.quat_wxyz)
    ground = first_pose.pos_m.copy()
    legs = plan_mission(ground, traj, controller, opt, config)
    for leg in legs:
        if leg.name != "track":
            i = env.geofence.first_outside(leg.ref[:, 0] + np.array([0, 0, LAND_BELOW_M + 1e-9]))
            if i is not None:
                raise FlyError(f"the {leg.name} leg would leave the geofence at "
                               f"{leg.ref[i, 0].round(2).tolist()} m")
    descent_ctrl_name = opt.transit_controller
    n_unlock = round(UNLOCK_S / dt)
    n_stop = max(1, round(STOP_S / dt))
    n_max = n_unlock + sum(leg.n_cycles for leg in legs) + round(MARGIN_S / dt)
    # preallocated log
    L_t = np.full(n_max, np.nan)
    L_x = np.full((n_max, 12), np.nan)
    L_ref = np.full((n_max, 2, 3), np.nan)
    L_sp = np.zeros((n_max, 4))
    L_mode = np.zeros(n_max, dtype=np.int8)
    L_leg = np.full(n_max, -1, dtype=np.int16)
    L_cycle = np.zeros(n_max)
    L_age = np.zeros(n_max)
    L_lat = np.zeros(n_max)
    L_ctrl = np.zeros(n_max)
    L_flags = np.zeros(n_max, dtype=np.int32)
    L_fresh = np.zeros(n_max, dtype=bool)
    events: list = []

    def event(t_s, text):
        events.append({"t_s": round(t_s, 3), "event": text})
        if on_event is not None:
            on_event(t_s, text)

    mode = MODE_UNLOCK
    leg_i, leg_j = 0, 0
    descent: Leg | None = None
    blind = None
    stop_left = n_stop
    safety: str | None = None
    handled_stops = 0
    hover_force = p.weight_n
    last_seq = first_pose.seq
    last_recv = first_pose.recv_s
    flags = first_pose.flags
    missed = overruns = 0
    fresh = source.wait(last_seq, time.perf_counter() + 10 * env.pose_timeout_s)
    if fresh is None:
        raise FlyError(f"no pose from {source.name} after the set-up")
    est.update(fresh.t_s, fresh.pos_m, fresh.quat_wxyz)
    last_seq, last_recv, flags = fresh.seq, fresh.recv_s, fresh.flags
    t_grid0 = fresh.recv_s + dt  # cycle 0 takes the next pose; poses arrive mid-window
    k = 0
    n = 0
    completed = False
    trip = math.radians(env.trip_tilt_deg)
    crashed = False
    fence_breach = False

    def start_descent(reason: str, t_s: float):
        nonlocal mode, descent, leg_j
        pos = est.state[0:3].copy()
        target = np.array([pos[0], pos[1], ground[2] - LAND_BELOW_M])
        leg = _leg("descent", descent_ctrl_name, min_jerk(pos, target, env.descent_speed_m_s),
                   LAND_SETTLE_S, dt, config)
        descent, leg_j, mode = leg, 0, MODE_DESCENT
        event(t_s, f"{reason}: controlled descent from "
                   f"({pos[0]:.2f}, {pos[1]:.2f}, {pos[2]:.2f}) m")

    def start_blind(reason: str, t_s: float):
        nonlocal mode, blind
        h = max(est.state[2] - ground[2], 0.0)
        vz0 = float(est.state[5])
        v, a = env.descent_speed_m_s, BLIND_ACCEL_M_S2
        az = -a if vz0 > -v else a  # from the climb rate at the loss to -v
        t_acc = abs(vz0 + v) / a
        h_acc = max(h + vz0 * t_acc + 0.5 * az * t_acc * t_acc, 0.0)
        total = t_acc + h_acc / v + BLIND_SETTLE_S
        blind = {"k0": k, "t_acc": t_acc, "az": az, "n": round(total / dt),
                 "force": hover_force}
        mode = MODE_BLIND
        event(t_s, f"{reason}: blind descent, motors off in {total:.1f} s")

    def start_stop(reason: str | None, t_s: float):
        nonlocal mode, stop_left
        mode, stop_left = MODE_STOP, n_stop
        if reason:
            event(t_s, f"{reason}: motors off")

    while n < n_max:
        nominal = t_grid0 + k * dt
        wait = nominal - WINDOW_EARLY * dt - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        sample = source.wait(last_seq, nominal + WINDOW_LATE * dt)
        t_cycle = time.perf_counter()
        if sample is not None:
            est.update(sample.t_s, sample.pos_m, sample.quat_wxyz)
            last_seq, last_recv, flags = sample.seq, sample.recv_s, sample.flags
            t_grid0 += max(-PLL_STEP * dt, min(PLL_STEP * dt, PLL_GAIN * (last_recv - nominal)))
        else:
            missed += 1
        if t_cycle - nominal > RESYNC_PERIODS * dt:
            overruns += 1
            t_grid0 = t_cycle - k * dt
        t_s = k * dt
        x = est.state
        age = t_cycle - last_recv
        airborne = mode in (MODE_MISSION, MODE_DESCENT)
        # ---- safety, most severe first
        stops = stop_requests() if stop_requests is not None else 0
        if link.lost.is_set():
            safety = safety or "link lost"
            event(t_s, f"link lost ({link.lost_reason}); the vehicle's watchdog levels it off "
                       "after 0.5 s and stops its motors after 2 s")
            break
        if stops > handled_stops:
            handled_stops = stops
            if mode == MODE_STOP:
                pass
            elif stops >= 2 or not airborne:
                safety = safety or "stop requested"
                start_stop("stop requested", t_s)
            else:
                safety = safety or "stop requested"
                start_descent("stop requested (again: motors off)", t_s)
        tilt = math.acos(max(-1.0, min(1.0, math.cos(x[6]) * math.cos(x[7]))))
        if mode in (MODE_MISSION, MODE_DESCENT, MODE_BLIND) and tilt > trip and not opt.dry_run:
            safety = safety or "tilt trip"
            crashed = True
            start_stop(f"measured tilt {math.degrees(tilt):.0f} deg over "
                       f"{env.trip_tilt_deg:g} deg", t_s)
        if airborne and mode != MODE_STOP and age > env.pose_timeout_s:
            safety = safety or "pose lost"
            start_blind(f"no pose for {age * 1e3:.0f} ms", t_s)
        if (mode in (MODE_MISSION, MODE_DESCENT) and not fence_breach
                and not env.geofence.inside_flight(x[0:3])):
            fence_breach = True
            safety = safety or "geofence"
            start_descent(f"geofence crossed at ({x[0]:.2f}, {x[1]:.2f}, {x[2]:.2f}) m", t_s)
        if flags & 16:  # the virtual vehicle reports a crash
            crashed = True
        # ---- command
        ref = None
        c0 = time.perf_counter()
        if mode == MODE_UNLOCK:
            sp = np.zeros(4)
            if k + 1 >= n_unlock:
                mode = MODE_MISSION
                event(t_s, "unlocked; take-off")
        elif mode in (MODE_MISSION, MODE_DESCENT):
            leg = legs[leg_i] if mode == MODE_MISSION else descent
            if leg_j >= leg.n_cycles:
                if mode == MODE_MISSION and leg_i + 1 < len(legs):
                    leg_i, leg_j = leg_i + 1, 0
                    leg = legs[leg_i]
                    if leg.name == "land":  # from where the vehicle is, not where it should be
                        target = leg.ref[-1, 0]
                        leg = legs[leg_i] = _leg("land", leg.controller_name,
                                                 min_jerk(x[0:3], target, opt.transit_speed_m_s),
                                                 LAND_SETTLE_S, dt, config)
                    event(t_s, f"{leg.name} ({leg.controller_name})")
                else:
                    completed = mode == MODE_MISSION
                    start_stop(None if completed else "descent timed out", t_s)
                    leg = None
            if leg is not None:
                ref = leg.ref[leg_j]
                yaw = np.array([leg.traj.yaw_rad])
                r = Reference.from_samples(leg_j * dt, ref[None], yaw)
                sp = np.asarray(leg.controller(x[None, :].copy(), r), dtype=float)[0].copy()
                if leg.name in ("land", "descent") and (
                        ref[0, 2] - ground[2] < LANDED_HEIGHT_M
                        and x[2] - ground[2] < LANDED_HEIGHT_M):
                    completed = mode == MODE_MISSION
                    event(t_s, "touch-down")
                    start_stop(None, t_s)
                    sp = np.zeros(4)
                leg_j += 1
            else:
                sp = np.zeros(4)
        else:
            sp = np.zeros(4)
        if mode == MODE_BLIND:
            j = k - blind["k0"]
            if j >= blind["n"]:
                start_stop("blind descent finished", t_s)
                sp = np.zeros(4)
            else:
                az = blind["az"] if j * dt < blind["t_acc"] else 0.0
                f_n = blind["force"] * (p.gravity_m_s2 + az) / p.gravity_m_s2
                sp = np.array([0.0, 0.0, 0.0, float(thrust_to_pwm(f_n, p))])
        if mode == MODE_STOP:
            sp = np.zeros(4)
        ctrl_s = time.perf_counter() - c0
        # ---- envelope
        if not np.all(np.isfinite(sp)):
            if mode != MODE_STOP:
                safety = safety or "non-finite setpoint"
                start_stop("non-finite setpoint", t_s)
            sp = np.zeros(4)
        sp[0:2] = np.clip(sp[0:2], -env.max_tilt_deg, env.max_tilt_deg)
        sp[3] = min(max(sp[3], 0.0), env.max_thrust_pwm)
        if (mode == MODE_MISSION and sp[3] > 0 and ref is not None
                and abs(ref[2, 2]) < SETTLED_ACC_M_S2 and abs(x[5]) < SETTLED_SPEED_M_S
                and x[2] - ground[2] > AIRBORNE_M):
            f_v = float(pwm_to_thrust(sp[3], p)) * math.cos(x[6]) * math.cos(x[7])
            hover_force += (dt / (HOVER_EMA_S + dt)) * (f_v - hover_force)
            hover_force = min(max(hover_force, HOVER_RANGE[0] * p.weight_n),
                              HOVER_RANGE[1] * p.weight_n)
        thrust = 0 if opt.dry_run else round(sp[3])
        link.send(float(sp[0]), float(sp[1]), float(sp[2]), thrust)
        t_sent = time.perf_counter()
        # ---- log (preallocated)
        L_t[n] = t_s
        L_x[n] = x
        if ref is not None:
            L_ref[n] = ref[0:2]
        L_sp[n] = (sp[0], sp[1], sp[2], thrust)
        L_mode[n] = mode
        L_leg[n] = leg_i if mode == MODE_MISSION else -1
        L_cycle[n] = t_cycle
        L_age[n] = t_cycle - last_recv
        L_lat[n] = t_sent - last_recv
        L_ctrl[n] = ctrl_s
        L_flags[n] = flags
        L_fresh[n] = sample is not None
        n += 1
        k += 1
        if mode == MODE_STOP:
            stop_left -= 1
            if stop_left <= 0:
                break
    else:
        safety = safety or "log full"
    if link.lost.is_set():
        event(k * dt, "mission ended (link lost: the motors are the vehicle's watchdog's now)")
    else:
        event(k * dt, "motors stopped; mission " + ("complete" if completed and safety is None
                                                    else f"ended ({safety or 'incomplete'})"))
    log = {"t_s": L_t[:n], "x": L_x[:n], "ref": L_ref[:n], "setpoint": L_sp[:n],
           "mode": L_mode[:n], "leg": L_leg[:n], "cycle_s": L_cycle[:n], "pose_age_s": L_age[:n],
           "latency_s": L_lat[:n], "control_s": L_ctrl[:n], "flags": L_flags[:n],
           "fresh": L_fresh[:n]}
    track_i = next(i for i, leg in enumerate(legs) if leg.name == "track")
    metrics = flight_metrics(log, legs[track_i], track_i, controller, dt)
    metrics.update({
        "crashed": bool(crashed), "out_of_bounds": bool(fence_breach),
        "completed": bool(completed and safety is None), "safety_event": safety,
        "dry_run": bool(opt.dry_run), "setpoints_sent": int(link.sent),
        "loop": {"rate_hz": config.control_hz, "cycles": int(n),
                 "period_ms": _stats_ms(np.diff(log["cycle_s"])),
                 "pose_age_ms": _stats_ms(log["pose_age_s"][log["fresh"]]),
                 "pose_to_setpoint_ms": _stats_ms(log["latency_s"][log["fresh"]]),
                 "missed_frames": int(missed), "resyncs": int(overruns)},
    })
    return FlightResult(metrics, log, events, bool(completed and safety is None), safety)


def flight_metrics(log: dict, track_leg: Leg, track_index: int, controller: str,
                   dt: float) -> dict:
    """``track``'s metrics document over the trajectory's own span, from the
    measured state (pose, filtered velocity) against the reference."""
    from agiletrack.experiments.runner import M_TO_CM, RMS_KEYS
    traj = track_leg.traj
    n_span = math.floor(traj.duration_s / dt + 1e-9) + 1
    sel = np.flatnonzero(log["leg"] == track_index)[:n_span]
    ref_all = track_leg.ref[:sel.size]
    if sel.size:
        x = log["x"][sel]
        err = np.concatenate([ref_all[:, 0] - x[:, 0:3], ref_all[:, 1] - x[:, 3:6]], axis=1)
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


def write_flight_log(log: dict, path) -> None:
    """The flight log in ``track --log``'s CSV columns, one row per control cycle
    (``t`` from the first setpoint; motor speeds are not measured off board: NaN)."""
    from agiletrack.experiments.runner import write_log_csv
    n = log["t_s"].shape[0]
    x = np.concatenate([log["x"], np.full((n, 4), np.nan)], axis=1)[:, None, :]
    write_log_csv({"t_s": log["t_s"], "x": x, "setpoint": log["setpoint"][:, None, :]}, path)


def parse_mocap(text: str) -> tuple[str, str]:
    kind, sep, host = text.partition(":")
    if not sep or not kind or not host:
        raise FlyError(f"--mocap: expected TYPE:HOST (e.g. vicon:192.168.1.10), got {text!r}")
    return kind.lower(), host


def sitl_pose_address(uri: str) -> tuple[str, int]:
    """The pose stream of the virtual Crazyflie behind a ``udp://HOST:PORT`` URI."""
    from urllib.parse import urlparse

    from agiletrack.hardware.protocol import POSE_PORT_OFFSET
    u = urlparse(uri)
    if u.scheme != "udp" or not u.hostname or not u.port:
        raise FlyError(f"--uri {uri}: the virtual vehicle's pose stream needs a udp://HOST:PORT "
                       "URI; for a radio URI give --mocap TYPE:HOST --body NAME")
    return u.hostname, u.port + POSE_PORT_OFFSET
