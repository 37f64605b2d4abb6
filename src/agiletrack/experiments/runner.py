"""Closed-loop evaluation: one controller on a batch of trajectories (docs/spec.md §5).

Each vehicle starts at rest, hovering at its trajectory's first point, every
integrator reset (thesis §3.1.3).  The batch runs at the control rate; metrics
accumulate as it runs (memory ``O(N)``), sampled at every control step
``t_k = t_start + k/control_hz`` within the trajectory's own span.  Full time
series are opt-in per vehicle (``record=[i, ...]``) and per-physics-step logs likewise
(``log=True``).

Per-vehicle metrics: RMS of ``x_d - x`` ... ``vz_d - vz`` in cm and cm/s, 3-D
position RMS, max position error, crash and out-of-bounds flags, the
reference's peak acceleration and speed; per batch, the controller's compute
time per control step (each call's wall time divided by N: the cost of one
vehicle-step when batched).

Out of bounds: leaving the trajectory's bounding box grown by
``BOUNDS_MARGIN_M`` horizontally and above, or the thesis box
(:data:`~agiletrack.core.arena.THESIS_BOX_M`, §4.2) when the trajectory lies inside it.

The loop itself is :class:`ClosedLoop`; :func:`run_batch` drives it over fixed
trajectories, and collision avoidance over a reference it re-plans every step.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from agiletrack.control.base import Controller, Reference
from agiletrack.core.arena import THESIS_BOX_M
from agiletrack.core.errors import ConfigError
from agiletrack.core.sim import ExitStatus, SimConfig, Simulator
from agiletrack.core.state import MOTOR_PWM, N_STATE, POS, PSI, VEL, Z
from agiletrack.core.units import motor_rpm, wrap_angle

BOUNDS_MARGIN_M = 0.5  # decision: margin around a non-thesis trajectory's bounding box
REF_CHUNK_STEPS = 100  # control steps of reference sampled per batch evaluation
M_TO_CM = 100.0

RMS_KEYS = ("x_cm", "y_cm", "z_cm", "vx_cm_s", "vy_cm_s", "vz_cm_s")


def bounds_box(traj) -> np.ndarray:
    """``(2, 3)`` [min, max] box a run must stay inside (see module doc)."""
    cp = traj.control_points_m
    lo, hi = cp.min(axis=0), cp.max(axis=0)
    if np.all(lo > THESIS_BOX_M[0]) and np.all(hi < THESIS_BOX_M[1]):
        return THESIS_BOX_M.copy()
    box = np.stack([lo - BOUNDS_MARGIN_M, hi + BOUNDS_MARGIN_M])
    box[0, Z] = 0.0  # down to the floor
    return box


@dataclass
class BatchResult:
    """Per-vehicle metrics ``(N,)`` arrays, plus optional recordings.

    ``recording`` (if asked for): dict of ``t_s (T,)``, ``state (T, M, 12)``,
    ``ref_pos_m (T, M, 3)``, ``ref_vel_m_s (T, M, 3)``, ``setpoint (T, M, 4)`` for
    the ``M`` recorded ``vehicles``.
    ``log`` (if asked for): ``t_s (K,)``, ``x (K, N, 16)`` (state + actual motor
    PWM), ``setpoint (K, N, 4)``, one row per physics tick.
    """

    controller: str
    rms: dict
    pos_rms_cm: np.ndarray
    max_pos_error_cm: np.ndarray
    crashed: np.ndarray
    out_of_bounds: np.ndarray
    ref_peak_accel_m_s2: np.ndarray
    ref_peak_speed_m_s: np.ndarray
    control_ms: np.ndarray  # per call, per vehicle
    yaw_rms_deg: np.ndarray  # flown yaw - reference yaw (a yaw spline's, or the constant)
    max_yaw_error_deg: np.ndarray
    recording: dict | None = None
    log: dict | None = None

    @property
    def n(self) -> int:
        return self.pos_rms_cm.shape[0]

    def run_metrics(self, i: int) -> dict:
        """docs/spec.md §7 metrics document of vehicle ``i``."""
        return {
            "controller": self.controller,
            "n_runs": 1,
            "rms": {**{k: float(v[i]) for k, v in self.rms.items()},
                    "pos_cm": float(self.pos_rms_cm[i])},
            "max_pos_error_cm": float(self.max_pos_error_cm[i]),
            "crashed": bool(self.crashed[i]),
            "out_of_bounds": bool(self.out_of_bounds[i]),
            "ref_peak_accel_m_s2": float(self.ref_peak_accel_m_s2[i]),
            "ref_peak_speed_m_s": float(self.ref_peak_speed_m_s[i]),
            "control_ms": self.control_ms_summary(),
            "yaw_rms_deg": float(self.yaw_rms_deg[i]),
            "max_yaw_error_deg": float(self.max_yaw_error_deg[i]),
        }

    #: the per-vehicle arrays (besides ``rms``, a dict of them): what a shard returns
    ARRAYS = ("pos_rms_cm", "max_pos_error_cm", "crashed", "out_of_bounds",
              "ref_peak_accel_m_s2", "ref_peak_speed_m_s", "yaw_rms_deg", "max_yaw_error_deg")

    def to_data(self) -> dict:
        """Every array (per vehicle, the timings, a recording), for a shard's result
        (:mod:`agiletrack.experiments.cluster`); :meth:`from_data` reads it back."""
        return {"controller": self.controller, "rms": dict(self.rms),
                **{k: getattr(self, k) for k in self.ARRAYS}, "control_ms": self.control_ms,
                "recording": self.recording}

    @classmethod
    def from_data(cls, d: dict) -> BatchResult:
        return cls(controller=d["controller"], rms=dict(d["rms"]),
                   **{k: np.asarray(d[k]) for k in cls.ARRAYS},
                   control_ms=np.asarray(d["control_ms"]), recording=d.get("recording"))

    @classmethod
    def concat(cls, parts) -> BatchResult:
        """One result of consecutive batches (shards) of one controller: the per-vehicle
        arrays and the timings joined in order, the one recording among them kept."""
        parts = list(parts)
        recs = [p.recording for p in parts if p.recording is not None]
        if len(recs) > 1:
            raise ConfigError("BatchResult.concat: more than one part holds a recording")
        return cls(controller=parts[0].controller,
                   rms={k: np.concatenate([p.rms[k] for p in parts]) for k in parts[0].rms},
                   **{k: np.concatenate([getattr(p, k) for p in parts]) for k in cls.ARRAYS},
                   control_ms=np.concatenate([p.control_ms for p in parts]),
                   recording=recs[0] if recs else None)

    def control_ms_summary(self) -> dict:
        c = self.control_ms
        return {"mean": float(c.mean()) if c.size else 0.0,
                "p99": float(np.percentile(c, 99)) if c.size else 0.0}

    def summary(self) -> dict:
        """Aggregate over runs (docs/spec.md §5): mean of per-run RMS, plus median and p95."""
        def stats(a):
            return {"mean": float(np.mean(a)), "median": float(np.median(a)),
                    "p95": float(np.percentile(a, 95))}
        rms = {k: float(np.mean(v)) for k, v in self.rms.items()}
        rms["pos_cm"] = float(np.mean(self.pos_rms_cm))
        return {
            "controller": self.controller,
            "n_runs": self.n,
            "rms": rms,
            "rms_stats": {**{k: stats(v) for k, v in self.rms.items()},
                          "pos_cm": stats(self.pos_rms_cm)},
            "max_pos_error_cm": float(np.max(self.max_pos_error_cm)),
            "crashed": int(np.sum(self.crashed)),
            "out_of_bounds": int(np.sum(self.out_of_bounds)),
            "ref_peak_accel_m_s2": float(np.max(self.ref_peak_accel_m_s2)),
            "ref_peak_speed_m_s": float(np.max(self.ref_peak_speed_m_s)),
            "control_ms": self.control_ms_summary(),
        }


def _sample_refs(trajs, t_rel: np.ndarray) -> np.ndarray:
    """Reference ``(S, N, 5, 3)`` (pos, vel, acc, jerk, snap) at times
    ``t_start + t_rel`` (``(S,)``, clamped to each span by the trajectory)."""
    out = np.empty((t_rel.shape[0], len(trajs), 5, 3))
    for i, tr in enumerate(trajs):
        out[:, i] = tr.evaluate_all(tr.t_start_s + t_rel)
    return out


class ClosedLoop:
    """One controller closing the loop around one batched simulator: the one
    closed-loop core that :func:`run_batch` and collision avoidance
    (:func:`agiletrack.experiments.avoid.run_trial`) drive.

    :meth:`reset` builds the simulator for a list of trajectories (vehicle ``i`` on
    trajectory ``i``), puts each vehicle at rest at its trajectory's first point
    and resets the controller; :meth:`measure` accumulates the tracking metrics of
    the true state against one sample of the reference (module doc); :meth:`step`
    builds the :class:`~agiletrack.control.base.Reference` with
    :meth:`~agiletrack.control.base.Reference.from_samples`, calls the controller
    on the observation (timed) and advances the simulator one control period;
    :meth:`result` is the :class:`BatchResult`.  The driver owns the clock and
    where the samples come from: :func:`run_batch` samples fixed trajectories in
    chunks and measures at every control step, avoidance re-plans the reference
    before every step and keeps its own metrics (clearance, goal error).

    Two other closed loops do not use it, and why:

    - the reinforcement-learning environment (:mod:`agiletrack.learning.env`) is
      stepped by the learner, one action at a time, and its setpoint comes from
      the policy's action through the altitude hold in a compiled kernel, not from
      a :class:`~agiletrack.control.base.Controller`; its reference is a
      per-episode table the observation kernel reads, each vehicle resets on its
      own when its episode ends, and a step returns a reward, not metrics;
    - the flight loop (:mod:`agiletrack.hardware.fly`) runs in real time against
      a radio link and a pose stream: no simulator to step (a cycle takes the pose
      that came, if one did, and gives a setpoint to send), the state is an
      estimate from poses that may be late or missing, and each cycle runs the
      safety envelope and the mission's legs (take-off, track, land, descents),
      each with its own controller and reference.

    What they share with it: the simulator (the environment), the
    :class:`~agiletrack.reference.trajectory.Trajectory` samples and
    :meth:`Reference.from_samples <agiletrack.control.base.Reference.from_samples>`
    (fly), the controllers (fly; the environment trains the policy the ``ppo``
    controller flies, and training validates it with :func:`run_batch`), the flight
    box :data:`~agiletrack.core.arena.THESIS_BOX_M` (the environment's walls), the
    same span rule (``floor(duration / dt)`` control steps past the first sample,
    each vehicle its own), and the metrics keys
    (:data:`RMS_KEYS`, :data:`M_TO_CM`: fly's ``flight_metrics`` writes the keys of
    :meth:`BatchResult.run_metrics`).
    """

    def __init__(self, controller: Controller, config: SimConfig | None = None, *,
                 seed=None, log: bool = False, plant_draw=None, skip_finished: bool = False):
        self.controller = controller
        #: mark the vehicles past their own span (not recorded) inactive in each
        #: :class:`~agiletrack.control.base.Reference`: no metric reads them
        self.skip_finished = bool(skip_finished)
        self.config = config if config is not None else SimConfig()
        self.seed = seed
        #: per-vehicle plants (:class:`~agiletrack.core.plant.PlantDraw`) instead of
        #: drawing ``config.plant`` from the seed: a sweep's blocks in one batch
        self.plant_draw = plant_draw
        self.log = log
        self.sim: Simulator | None = None
        self.obs: np.ndarray | None = None

    @property
    def dt_s(self) -> float:
        return self.config.control_dt_s

    @property
    def n(self) -> int:
        return len(self.trajectories)

    def reset(self, trajectories, *, start_offset_m=None, record=None) -> np.ndarray:
        """A fresh simulator (seeded by ``seed``) with vehicle ``i`` hovering at rest
        at trajectory ``i``'s first point (displaced by ``start_offset_m`` ``(N, 3)``
        or ``(3,)``), the controller reset, the metrics cleared.  ``record``: vehicle
        indices whose time series to keep.  Returns the first observation ``(N, 12)``."""
        trajs = list(trajectories)
        n = len(trajs)
        if n < 1:
            raise ConfigError("run_batch: need at least one trajectory")
        config = self.config
        dt = config.control_dt_s
        self.trajectories = trajs
        #: each vehicle's last sample index within its own span: samples k = 0..this
        self.last_sample = np.array([math.floor(tr.duration_s / dt + 1e-9) for tr in trajs])
        #: samples of the longest span, inclusive of its end
        self.n_samples = int(self.last_sample.max()) + 1
        self.yaw_rad = np.array([tr.yaw_rad for tr in trajs], dtype=float)
        turns = np.array([tr.turns for tr in trajs], dtype=bool)
        #: the vehicles whose trajectory has a yaw spline, or None when none has
        self.turning = turns if turns.any() else None
        self._boxes = np.stack([bounds_box(tr) for tr in trajs])  # (N, 2, 3)

        sim = self.sim = Simulator(n, config, seed=self.seed, plant_draw=self.plant_draw)
        start = np.stack([tr.evaluate(tr.t_start_s, 0)[0] for tr in trajs])
        if start_offset_m is not None:
            start = start + np.broadcast_to(np.asarray(start_offset_m, dtype=float), start.shape)
        sim.reset(start, self.yaw_rad)
        if sim.plant is not None:  # a perturbed vehicle starts from a settled hover
            sim.settle()
        self.controller.reset(n, config, trajs)

        self._sq = np.zeros((n, 6))
        self._count = np.zeros(n)
        self._max_err = np.zeros(n)
        self._oob = np.zeros(n, dtype=bool)
        self._crashed = np.zeros(n, dtype=bool)
        self._peak_acc = np.zeros(n)
        self._peak_speed = np.zeros(n)
        self._yaw_sq = np.zeros(n)
        self._yaw_max = np.zeros(n)
        self._yaw_memo = (None, None, None)  # (t_s, yaw, rate) last sampled
        self._ctrl_ms: list[float] = []
        self._k = -1  # the last sample measured
        self._stepped = True  # whether the controller was called on it
        self._rec = None
        if record is not None:
            ri = np.asarray(record, dtype=int)
            m, t = ri.shape[0], self.n_samples
            self._rec = {"t_s": np.arange(t) * dt, "state": np.empty((t, m, N_STATE)),
                         "ref_pos_m": np.empty((t, m, 3)), "ref_vel_m_s": np.empty((t, m, 3)),
                         "setpoint": np.empty((t, m, 4)), "vehicles": ri}
        self._logs_x: list[np.ndarray] = []
        self._logs_sp: list[np.ndarray] = []
        self.obs = sim.observe()
        return self.obs

    def _yaw_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray | None]:
        """Each vehicle's reference yaw ``(N,)`` at ``t_s`` into its trajectory, and the
        yaw rate ``(N,)`` (``None`` when no trajectory turns): the yaw splines sampled,
        the constant yaws as they are."""
        if self.turning is None:
            return self.yaw_rad, None
        if self._yaw_memo[0] == t_s:  # a sample's measure and its step ask for the same t
            return self._yaw_memo[1:]
        yaw, rate = self.yaw_rad.copy(), np.zeros(self.n)
        for i in np.flatnonzero(self.turning):
            tr = self.trajectories[i]
            yaw[i] = tr.yaw(tr.t_start_s + t_s)[0]
            rate[i] = tr.yaw(tr.t_start_s + t_s, 1)[0]
        self._yaw_memo = (t_s, yaw, rate)
        return yaw, rate

    def measure(self, k: int, samples: np.ndarray) -> None:
        """Accumulate the metrics of sample ``k`` (the reference ``samples``
        ``(N, 5, 3)`` against the true state, for the vehicles within their own
        span) and record it."""
        sim = self.sim
        r = samples
        x = sim.state
        active = k <= self.last_sample
        err = np.concatenate([r[:, 0] - x[:, POS], r[:, 1] - x[:, VEL]], axis=1)
        self._sq[active] += err[active] ** 2
        self._count += active
        pe = np.sqrt(np.sum(err[:, 0:3] ** 2, axis=1))
        self._max_err = np.where(active, np.maximum(self._max_err, pe), self._max_err)
        boxes = self._boxes
        outside = np.any((x[:, POS] <= boxes[:, 0]) | (x[:, POS] >= boxes[:, 1]), axis=1)
        self._oob |= active & outside
        self._crashed |= active & (sim.status != ExitStatus.FLYING)
        self._peak_acc = np.where(active, np.maximum(self._peak_acc,
                                                     np.linalg.norm(r[:, 2], axis=1)),
                                  self._peak_acc)
        self._peak_speed = np.where(active, np.maximum(self._peak_speed,
                                                       np.linalg.norm(r[:, 1], axis=1)),
                                    self._peak_speed)
        yaw_err = np.abs(wrap_angle(x[:, PSI] - self._yaw_at(k * self.dt_s)[0]))
        self._yaw_sq += np.where(active, yaw_err ** 2, 0.0)
        self._yaw_max = np.where(active, np.maximum(self._yaw_max, yaw_err), self._yaw_max)
        rec = self._rec
        if rec is not None:
            ri = rec["vehicles"]
            rec["state"][k] = x[ri]
            rec["ref_pos_m"][k] = r[ri, 0]
            rec["ref_vel_m_s"][k] = r[ri, 1]
        self._k, self._stepped = k, False

    def step(self, t_s: float, samples: np.ndarray) -> np.ndarray:
        """One control period: the controller on the last observation and the
        reference ``samples`` ``(N, 5, 3)`` at ``t_s``, then the simulator.  Returns
        the setpoint ``(N, 4)``; the new observation is :attr:`obs`."""
        active = None
        if self.skip_finished:  # the step from sample k is measured at k + 1 at the earliest
            active = self._k < self.last_sample
            if self._rec is not None:
                active[self._rec["vehicles"]] = True
        yaw, rate = self._yaw_at(t_s)
        ref = Reference.from_samples(t_s, samples, yaw, active, rate, self.turning)
        t0 = time.perf_counter()
        sp = self.controller(self.obs, ref)
        self._ctrl_ms.append((time.perf_counter() - t0) * 1e3 / self.n)
        if self._rec is not None and not self._stepped:
            self._rec["setpoint"][self._k] = sp[self._rec["vehicles"]]
        self._stepped = True
        if self.log:
            self.obs, lx, lsp = self.sim.step(sp, log=True)
            self._logs_x.append(lx)
            self._logs_sp.append(lsp)
        else:
            self.obs = self.sim.step(sp)
        return sp

    def result(self) -> BatchResult:
        """The metrics so far (module doc), the recording and the log."""
        rec = self._rec
        if rec is not None and not self._stepped:  # the last sample: the setpoint in force
            rec["setpoint"][self._k] = self.sim.setpoint[rec["vehicles"]]
        rms_all = np.sqrt(self._sq / np.maximum(self._count, 1)[:, None])
        scale = np.array([M_TO_CM] * 6)
        rms_cm = rms_all * scale
        rms = {key: rms_cm[:, i] for i, key in enumerate(RMS_KEYS)}
        pos_rms = np.sqrt(np.sum(rms_cm[:, 0:3] ** 2, axis=1))
        logd = None
        if self.log:
            lx = np.concatenate(self._logs_x)
            logd = {"t_s": np.arange(1, lx.shape[0] + 1) * self.config.dt_s, "x": lx,
                    "setpoint": np.concatenate(self._logs_sp)}
        return BatchResult(controller=self.controller.name, rms=rms, pos_rms_cm=pos_rms,
                           max_pos_error_cm=self._max_err * M_TO_CM, crashed=self._crashed,
                           out_of_bounds=self._oob, ref_peak_accel_m_s2=self._peak_acc,
                           ref_peak_speed_m_s=self._peak_speed,
                           control_ms=np.array(self._ctrl_ms, dtype=float),
                           yaw_rms_deg=np.degrees(np.sqrt(self._yaw_sq
                                                          / np.maximum(self._count, 1))),
                           max_yaw_error_deg=np.degrees(self._yaw_max),
                           recording=rec, log=logd)


def run_batch(controller: Controller, trajectories, config: SimConfig | None = None, *,  # noqa: PLR0913  (keyword-only options)
              seed=None, record=None, log: bool = False, start_offset_m=None,
              progress=None, plant_draw=None, skip_finished: bool = False) -> BatchResult:
    """Fly ``controller`` on every trajectory at once (vehicle ``i`` on trajectory ``i``):
    a :class:`ClosedLoop` measured at every control step ``k = 0 ..`` to the end of
    the longest trajectory, the reference sampled ``REF_CHUNK_STEPS`` steps at a time.

    ``record``: vehicle indices whose time series to keep (``None``: none); the
    recording's vehicle axis follows that list.  ``start_offset_m`` ``(N, 3)``
    (or ``(3,)``) displaces the hover start from each trajectory's first point
    (initial-error studies); default none.

    ``progress``, if given, is called as ``progress(done_steps, total_steps)``.
    ``plant_draw``: each vehicle's plant (a
    :class:`~agiletrack.core.plant.PlantDraw`), else ``config.plant`` drawn from ``seed``.
    ``skip_finished``: a vehicle past its own span (and not recorded) is inactive in the
    controller's reference (:class:`~agiletrack.control.base.Reference`): every metric the
    same, its flight after its span not (the batch flies to the longest span's end).
    """
    loop = ClosedLoop(controller, config, seed=seed, log=log, plant_draw=plant_draw,
                      skip_finished=skip_finished)
    loop.reset(trajectories, start_offset_m=start_offset_m, record=record)
    trajs, dt, n_steps = loop.trajectories, loop.dt_s, loop.n_samples
    refs = None
    for k in range(n_steps):
        j = k % REF_CHUNK_STEPS
        if j == 0:
            t_rel = (k + np.arange(min(REF_CHUNK_STEPS, n_steps - k))) * dt
            refs = _sample_refs(trajs, t_rel)
        r = refs[j]
        loop.measure(k, r)  # metrics on the true state, within each vehicle's own span
        if k == n_steps - 1:
            break
        loop.step(k * dt, r)
        if progress is not None:
            progress(k + 1, n_steps)
    return loop.result()


LOG_COLUMNS = ("t", "x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r",
               "rpm1", "rpm2", "rpm3", "rpm4",
               "sp_roll_deg", "sp_pitch_deg", "sp_yawrate_deg_s", "sp_thrust_pwm")
#: the reference beside the state, where the log is given its trajectory (SI, radians)
REF_LOG_COLUMNS = ("ref_x", "ref_y", "ref_z", "ref_vx", "ref_vy", "ref_vz", "ref_yaw")


def write_log_csv(log: dict, path, params=None, vehicle: int = 0, trajectory=None) -> None:
    """The per-physics-step log of one vehicle as CSV (``track --log``): ``t`` [s],
    the 12 states of Eq. 2.1 (SI, radians), the four actual motor speeds [RPM]
    and the setpoint in force; with ``trajectory`` (the vehicle's) also the reference
    at that time, :data:`REF_LOG_COLUMNS` (the trajectory at ``t_start + t``, which the
    tracker samples at its control steps).  Written atomically."""
    from agiletrack.core._io import atomic_path
    from agiletrack.core.params import CRAZYFLIE
    p = params if params is not None else CRAZYFLIE
    x = log["x"][:, vehicle]
    pwm = x[:, MOTOR_PWM]
    rpm = motor_rpm(pwm, p.rpm_per_pwm, p.rpm_offset, p.motor_off_pwm)
    cols = [log["t_s"], x[:, :N_STATE], rpm, log["setpoint"][:, vehicle]]
    header = LOG_COLUMNS
    if trajectory is not None:
        t = trajectory.t_start_s + np.asarray(log["t_s"], dtype=float)
        cols += [trajectory.evaluate(t, 0), trajectory.evaluate(t, 1),
                 trajectory.yaw(t)[:, None]]
        header = LOG_COLUMNS + REF_LOG_COLUMNS
    table = np.column_stack(cols)
    with atomic_path(path, ".csv") as tmp:
        np.savetxt(tmp, table, delimiter=",", header=",".join(header), comments="",
                   fmt="%.9g")
