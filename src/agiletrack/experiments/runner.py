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
(0 < x < 4, 0 < y < 4, 0 < z < 2 m, §4.2) when the trajectory lies inside it.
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
    box[0, 2] = 0.0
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
        }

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


def _record(rec, k, x, r, sp) -> None:
    ri = rec["vehicles"]
    rec["state"][k] = x[ri]
    rec["ref_pos_m"][k] = r[ri, 0]
    rec["ref_vel_m_s"][k] = r[ri, 1]
    rec["setpoint"][k] = sp[ri]


def run_batch(controller: Controller, trajectories, config: SimConfig | None = None, *,
              seed=None, record=None, log: bool = False, start_offset_m=None,
              progress=None) -> BatchResult:
    """Fly ``controller`` on every trajectory at once (vehicle ``i`` on trajectory ``i``).

    ``record``: vehicle indices whose time series to keep (``None``: none); the
    recording's vehicle axis follows that list.  ``start_offset_m`` ``(N, 3)``
    (or ``(3,)``) displaces the hover start from each trajectory's first point
    (initial-error studies); default none.

    ``progress``, if given, is called as ``progress(done_steps, total_steps)``.
    """
    trajs = list(trajectories)
    n = len(trajs)
    if n < 1:
        raise ConfigError("run_batch: need at least one trajectory")
    config = config if config is not None else SimConfig()
    dt = config.control_dt_s
    n_steps_i = np.array([math.floor(tr.duration_s / dt + 1e-9) for tr in trajs])
    n_steps = int(n_steps_i.max()) + 1  # samples k = 0..max, inclusive of the end
    yaw = np.array([tr.yaw_rad for tr in trajs], dtype=float)
    boxes = np.stack([bounds_box(tr) for tr in trajs])  # (N, 2, 3)

    sim = Simulator(n, config, seed=seed)
    start = np.stack([tr.evaluate(tr.t_start_s, 0)[0] for tr in trajs])
    if start_offset_m is not None:
        start = start + np.broadcast_to(np.asarray(start_offset_m, dtype=float), start.shape)
    sim.reset(start, yaw)
    controller.reset(n, config, trajs)

    sq = np.zeros((n, 6))
    count = np.zeros(n)
    max_err = np.zeros(n)
    oob = np.zeros(n, dtype=bool)
    crashed = np.zeros(n, dtype=bool)
    peak_acc = np.zeros(n)
    peak_speed = np.zeros(n)
    ctrl_ms = np.empty(n_steps)
    rec = None
    if record is not None:
        ri = np.asarray(record, dtype=int)
        m = ri.shape[0]
        rec = {"t_s": np.arange(n_steps) * dt, "state": np.empty((n_steps, m, 12)),
               "ref_pos_m": np.empty((n_steps, m, 3)), "ref_vel_m_s": np.empty((n_steps, m, 3)),
               "setpoint": np.empty((n_steps, m, 4)), "vehicles": ri}
    logs_x, logs_sp = [], []

    refs = None
    obs = sim.observe()
    for k in range(n_steps):
        j = k % REF_CHUNK_STEPS
        if j == 0:
            t_rel = (k + np.arange(min(REF_CHUNK_STEPS, n_steps - k))) * dt
            refs = _sample_refs(trajs, t_rel)
        r = refs[j]
        # metrics on the true state, within each vehicle's own span
        x = sim.state
        active = k <= n_steps_i
        err = np.concatenate([r[:, 0] - x[:, 0:3], r[:, 1] - x[:, 3:6]], axis=1)
        sq[active] += err[active] ** 2
        count += active
        pe = np.sqrt(np.sum(err[:, 0:3] ** 2, axis=1))
        max_err = np.where(active, np.maximum(max_err, pe), max_err)
        outside = np.any((x[:, 0:3] <= boxes[:, 0]) | (x[:, 0:3] >= boxes[:, 1]), axis=1)
        oob |= active & outside
        crashed |= active & (sim.status != ExitStatus.FLYING)
        peak_acc = np.where(active, np.maximum(peak_acc, np.linalg.norm(r[:, 2], axis=1)), peak_acc)
        peak_speed = np.where(active, np.maximum(peak_speed, np.linalg.norm(r[:, 1], axis=1)),
                              peak_speed)
        if k == n_steps - 1:
            if rec is not None:
                _record(rec, k, x, r, sim.setpoint)
            ctrl_ms = ctrl_ms[:k]
            break

        ref = Reference.from_samples(k * dt, r, yaw)
        t0 = time.perf_counter()
        sp = controller(obs, ref)
        ctrl_ms[k] = (time.perf_counter() - t0) * 1e3 / n
        if rec is not None:
            _record(rec, k, x, r, sp)
        if log:
            obs, lx, lsp = sim.step(sp, log=True)
            logs_x.append(lx)
            logs_sp.append(lsp)
        else:
            obs = sim.step(sp)
        if progress is not None:
            progress(k + 1, n_steps)

    rms_all = np.sqrt(sq / np.maximum(count, 1)[:, None])
    scale = np.array([M_TO_CM] * 6)
    rms_cm = rms_all * scale
    rms = {key: rms_cm[:, i] for i, key in enumerate(RMS_KEYS)}
    pos_rms = np.sqrt(np.sum(rms_cm[:, 0:3] ** 2, axis=1))
    logd = None
    if log:
        lx = np.concatenate(logs_x)
        logd = {"t_s": np.arange(1, lx.shape[0] + 1) * config.dt_s, "x": lx,
                "setpoint": np.concatenate(logs_sp)}
    return BatchResult(controller=controller.name, rms=rms, pos_rms_cm=pos_rms,
                       max_pos_error_cm=max_err * M_TO_CM, crashed=crashed, out_of_bounds=oob,
                       ref_peak_accel_m_s2=peak_acc, ref_peak_speed_m_s=peak_speed,
                       control_ms=ctrl_ms, recording=rec, log=logd)


LOG_COLUMNS = ("t", "x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r",
               "rpm1", "rpm2", "rpm3", "rpm4",
               "sp_roll_deg", "sp_pitch_deg", "sp_yawrate_deg_s", "sp_thrust_pwm")


def write_log_csv(log: dict, path, params=None, vehicle: int = 0) -> None:
    """The per-physics-step log of one vehicle as CSV (``track --log``): ``t`` [s],
    the 12 states of Eq. 2.1 (SI, radians), the four actual motor speeds [RPM]
    and the setpoint in force.  Written atomically."""
    from agiletrack.core._io import atomic_path
    from agiletrack.core.params import CRAZYFLIE
    p = params if params is not None else CRAZYFLIE
    x = log["x"][:, vehicle]
    pwm = x[:, 12:16]
    rpm = np.where(pwm < p.motor_off_pwm, 0.0, p.rpm_per_pwm * pwm + p.rpm_offset)
    table = np.column_stack([log["t_s"], x[:, :12], rpm, log["setpoint"][:, vehicle]])
    with atomic_path(path, ".csv") as tmp:
        np.savetxt(tmp, table, delimiter=",", header=",".join(LOG_COLUMNS), comments="",
                   fmt="%.9g")
