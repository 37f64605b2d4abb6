"""The plant model at run time: what :class:`~agiletrack.core.sim.Simulator` does
with a :class:`~agiletrack.core.plant.PlantDraw` (docs/robustness.md).

- **Parameters**: each vehicle's row of the packed parameters
  (:func:`~agiletrack.core.dynamics.pack_params`) takes its mass, inertia, rotor
  factors, motor poles, centre of mass and ground effect once, at reset; its wind
  and its battery's command cap every control period (held over the period).
- **Radio**: the setpoint sent at the start of a period arrives ``latency`` plus a
  jitter of whole ticks later, in order, or never (``setpoint_loss``); the kernel
  switches to each at its tick and runs the commander's watchdog (the firmware
  preset's level-off and shutdown times).
- **Sensing**: the observation is the true state plus white attitude noise and a
  first-order Gauss-Markov attitude bias, gyro noise, position noise with lost
  frames (the last position again), and, with ``velocity_from_position``, the
  velocity fly estimates: the second-order backward difference of the observed
  positions through a first-order low-pass (:func:`backward_difference_weights`).

Every random number is counter-based on the vehicle's key and its own control step
(:mod:`agiletrack.core.rng`), so a vehicle's run does not depend on its batch.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from agiletrack.core import (
    _jit,  # noqa: F401  (kernel cache location; before any @njit)
    rng,
)
from agiletrack.core import dynamics as dyn
from agiletrack.core._jit import leaf, row, row_kernel
from agiletrack.core.plant import Dist, PlantDraw
from agiletrack.core.rng import block_key, normal_in_block, stream_key, uniform_at
from agiletrack.core.state import ATT, POS, RATES, VEL
from agiletrack.core.wind import (
    DrydenFilter,
    Gusts,
    dryden_advance_one,
    dryden_output_one,
    gust_one,
)

# counter streams of the run-time noise (the wind module has its own)
_S_SENSE, _S_BIAS0, _S_DROP, _S_RADIO = range(1, 5)
_ATT0 = ATT.start
_RATE0 = RATES.start
_POS0 = POS.start
_VEL0 = VEL.start


def _top(v) -> float:
    """A field's largest value: a distribution's upper end, or the value."""
    return v.support[1] if isinstance(v, Dist) else float(v)


@leaf
def backward_difference_weights(h1, h2):
    """Weights ``(c0, c1, c2)`` of the second-order backward difference
    ``c0 y_k - c1 y_{k-1} + c2 y_{k-2}`` on stamps ``h1 = t_k - t_{k-1}``,
    ``h2 = t_{k-1} - t_{k-2}`` (possibly uneven): exact for constant acceleration."""
    c0 = (2 * h1 + h2) / (h1 * (h1 + h2))
    c1 = (h1 + h2) / (h1 * h2)
    c2 = h1 / (h2 * (h1 + h2))
    return c0, c1, c2


class PlantRuntime:
    """The run-time side of one draw for ``N`` vehicles (module doc)."""

    def __init__(self, draw: PlantDraw, config, seed):
        self.draw = draw
        self.seed = seed
        self.config = config
        n = self.n = draw.n
        m = draw.model
        c = config
        self.hz = c.physics_hz
        self.tpc = c.ticks_per_control
        self.dt_c = c.control_dt_s
        self.base = dyn.pack_params(c.params, c.disturbance_force_n)
        self.P2 = np.empty((n, dyn.N_PARAMS))
        self._apply(np.arange(n))
        # radio
        # on where this draw or any later draw of the model (an episode's) needs it
        self.radio_on = draw.any_model("radio") or m.radio
        self.sensing_on = draw.any_model("sensing") or m.sensing
        self.air_on = draw.any_model("air") or m.air
        self.sag_on = bool(np.any(draw["battery_sag_per_s"] != 0)) or _top(
            m.battery_sag_per_s) > 0
        if self.radio_on:
            # the queue holds the longest delay any draw of the model can give (an
            # episode's redraw may exceed this batch's first draw)
            reach = max(int(np.max(np.rint((draw["latency_s"] + draw["latency_jitter_s"])
                                           * self.hz))),
                        round((_top(m.latency_s) + _top(m.latency_jitter_s)) * self.hz))
            self.q = int(reach // self.tpc) + 2
            self.rx_t = np.full((n, self.q), -1, dtype=np.int64)
            self.rx_sp = np.zeros((n, self.q, 4))
            self.last_arr = np.zeros(n, dtype=np.int64)
            self.last_rx = np.zeros(n, dtype=np.int64)
            fw = c.firmware
            self.wdt = np.array([round(fw.level_off_after_s * self.hz),
                                 round(fw.shutdown_after_s * self.hz)], dtype=np.int64)
            self.ev_n = np.zeros(n, dtype=np.int64)
            self.ev_tick = np.zeros((n, self.q), dtype=np.int64)
            self.ev_sp = np.zeros((n, self.q, 4))
        if self.sensing_on:
            self.bias = np.zeros((n, 3))
            self.pos_obs = np.zeros((n, 3))
            self.p1 = np.zeros((n, 3))
            self.p2 = np.zeros((n, 3))
            self.t1 = np.zeros(n)
            self.t2 = np.zeros(n)
            self.frames = np.zeros(n, dtype=np.int64)
            self.vel = np.zeros((n, 3))
            self.bias_a = math.exp(-self.dt_c / m.attitude_bias_tau_s)
        if self.air_on:
            self.dryden = DrydenFilter(m.turbulence_length_m, m.turbulence_airspeed_m_s,
                                       self.dt_c)
            self.lon = np.zeros(n)
            self.lat = np.zeros((n, 2, 2))
            self.gusts = Gusts(n, m.gust_rate_hz, m.gust_duration_s, self.dt_c)
        else:
            self.lon = np.zeros(0)
            self.lat = np.zeros((0, 2, 2))
        self._kernel_values()

    def _kernel_values(self) -> None:
        """The draw's figures as the kernels read them (once a draw, not every period)."""
        d = self.draw
        self._lat_ticks = np.rint(d["latency_s"] * self.hz).astype(np.int64)
        self._jitter_ticks = np.rint(d["latency_jitter_s"] * self.hz).astype(np.int64)
        self._att_noise_rad = np.deg2rad(d["attitude_noise_deg"])
        self._att_bias_rad = np.deg2rad(d["attitude_bias_deg"])
        self._gyro_noise_rad_s = np.deg2rad(d["gyro_noise_deg_s"])
        self._wind = np.ascontiguousarray(np.column_stack(
            [d["wind_x_m_s"], d["wind_y_m_s"], d["wind_z_m_s"], d["turbulence_std_m_s"]]))
        self._gust_peak = np.ascontiguousarray(d["gust_m_s"])

    # ---------------------------------------------------------------- parameters
    def _apply(self, idx) -> None:
        """Rows ``idx`` of the packed parameters from the draw."""
        d, b, P = self.draw, self.base, self.P2
        P[idx] = b
        mass = b[dyn.P_MASS] + d["added_mass_kg"][idx]
        P[idx, dyn.P_MASS] = mass
        P[idx, dyn.P_INV_MASS] = 1.0 / mass
        for k, inv in ((dyn.P_IXX, dyn.P_INV_IXX), (dyn.P_IYY, dyn.P_INV_IYY),
                       (dyn.P_IZZ, dyn.P_INV_IZZ)):
            inertia = b[k] * d["inertia_scale"][idx]
            P[idx, k] = inertia
            P[idx, inv] = 1.0 / inertia
        P[idx, dyn.P_KT1:dyn.P_KT1 + 4] = d.motor_thrust[idx]
        P[idx, dyn.P_POLE1:dyn.P_POLE1 + 4] = b[dyn.P_POLE] / d.motor_lag[idx]
        P[idx, dyn.P_COMX] = d["com_offset_x_m"][idx]
        P[idx, dyn.P_COMY] = d["com_offset_y_m"][idx]
        if d.model.ground_effect:
            P[idx, dyn.P_GE_R] = d.model.rotor_radius_m

    def redraw(self, idx, vehicle_ids) -> None:
        """New plants for the vehicles ``idx`` (ids ``vehicle_ids``): an episode's
        domain randomisation."""
        new = self.draw.model.draw(len(idx), self.seed, vehicle_ids)
        d = self.draw
        d.ids[idx] = new.ids
        d.keys[idx] = new.keys
        for k, v in new.values.items():
            d.values[k][idx] = v
        d.motor_thrust[idx] = new.motor_thrust
        d.motor_lag[idx] = new.motor_lag
        self._apply(idx)
        self._kernel_values()

    # ---------------------------------------------------------------- snapshots
    _STATE = ("P2", "rx_t", "rx_sp", "last_arr", "last_rx", "bias", "pos_obs", "p1", "p2",
              "t1", "t2", "frames", "vel", "lon", "lat")

    def snapshot(self) -> dict:
        """Copies of every array the run continues from (the draw included)."""
        out = {k: getattr(self, k).copy() for k in self._STATE if hasattr(self, k)}
        d = self.draw
        out.update({"draw_ids": d.ids.copy(), "draw_keys": d.keys.copy(),
                    "draw_thrust": d.motor_thrust.copy(), "draw_lag": d.motor_lag.copy()})
        out.update({f"draw_{k}": v.copy() for k, v in d.values.items()})
        if self.air_on:
            out["gust_t0"] = self.gusts.t0.copy()
            out["gust_dir"] = self.gusts.dir.copy()
        return out

    def restore(self, snap: dict) -> None:
        for k in self._STATE:
            if hasattr(self, k):
                getattr(self, k)[...] = snap[k]
        d = self.draw
        d.ids[:] = snap["draw_ids"]
        d.keys[:] = snap["draw_keys"]
        d.motor_thrust[:] = snap["draw_thrust"]
        d.motor_lag[:] = snap["draw_lag"]
        for k, v in d.values.items():
            v[:] = snap[f"draw_{k}"]
        if self.air_on:
            self.gusts.t0[:] = snap["gust_t0"]
            self.gusts.dir[:] = snap["gust_dir"]
        self._kernel_values()

    # ---------------------------------------------------------------- reset
    def reset(self, idx, state) -> None:
        """Run-time state of the vehicles ``idx`` as at a fresh start, the true state
        ``state`` (``(M, 12)``) their first pose."""
        d = self.draw
        keys = d.keys[idx]
        zero = np.zeros(len(idx), dtype=np.int64)
        if self.radio_on:
            self.rx_t[idx] = -1
            self.last_arr[idx] = 0
            self.last_rx[idx] = 0
        if self.sensing_on:
            sb = np.deg2rad(d["attitude_bias_deg"][idx])
            self.bias[idx] = sb[:, None] * rng.normals(keys, _S_BIAS0, zero, 3)
            self.pos_obs[idx] = state[:, POS]
        if self.air_on:
            lon, lat = self.dryden.start(keys)
            self.lon[idx] = lon
            self.lat[idx] = lat
            self.gusts.reset(idx)
        self.P2[idx, dyn.P_PWM_CAP] = self.base[dyn.P_PWM_CAP]

    # ---------------------------------------------------------------- stepping
    def before_period(self, sp: np.ndarray, local_tick: np.ndarray, local_step: np.ndarray,
                      parallel: bool = False):
        """Set this period's wind and command cap; send ``sp`` over the link.  Returns
        the kernel's radio tuple (or ``None``)."""
        d = self.draw
        if self.sag_on or self.air_on:
            b = self.base
            if self.air_on:
                f, g = self.dryden, self.gusts
                air = (f.c, f.a1, f.b1, f.ad, f.lq, g.t0, g.dir, g.p_start, g.duration_s)
            else:
                air = _NO_AIR
            kern = row_kernel(_air_and_battery_parallel, _air_and_battery_rows, parallel, self.n)
            kern(self.P2, local_tick, local_step, self.hz, self.dt_c, self.sag_on, self.air_on,
                 d["battery_sag_per_s"], b[dyn.P_RPM_A] * b[dyn.P_PWM_MAX] + b[dyn.P_RPM_B],
                 b[dyn.P_RPM_A], b[dyn.P_RPM_B], self._wind, self._gust_peak, d.keys, self.lon,
                 self.lat, *air)
        if not self.radio_on:
            return None
        kern = row_kernel(_radio_parallel, _radio_rows, parallel, self.n)
        kern(np.ascontiguousarray(sp, dtype=float), d.keys, local_tick, local_step,
             self._lat_ticks, self._jitter_ticks, d["setpoint_loss"], self.last_arr, self.rx_t,
             self.rx_sp, self.ev_n, self.ev_tick, self.ev_sp, self.tpc)
        return self.ev_n, self.ev_tick, self.ev_sp, self.last_rx, self.wdt

    def sense(self, obs: np.ndarray, local_step: np.ndarray, parallel: bool = False) -> None:
        """The observation from the true state ``obs`` (``(N, 12)``, in place) at the
        vehicles' control steps ``local_step`` (0 at reset: the first pose)."""
        if not self.sensing_on:
            return
        d = self.draw
        m = d.model
        kern = row_kernel(_sense_parallel, _sense_rows, parallel, self.n)
        kern(obs, d.keys, np.asarray(local_step, dtype=np.int64), self._att_noise_rad,
             self._att_bias_rad, self._gyro_noise_rad_s, d["position_noise_m"],
             d["mocap_dropout"], self.bias, self.pos_obs, self.p1, self.p2, self.t1, self.t2,
             self.frames, self.vel, self.bias_a, self.dt_c, m.velocity_from_position,
             m.velocity_tau_s)


_NO_AIR = (np.zeros(3), 0.0, 0.0, np.zeros((2, 2)), np.zeros((2, 2)), np.zeros(0),
           np.zeros((0, 2)), 0.0, 1.0)


@row
def _air_and_battery_one(i, P2, local_tick, local_step, hz, dt_c, sag_on, air_on, sag, rpm_full,
                         rpm_a, rpm_b, wind, gust_peak, keys, lon, lat, c, a1, b1, ad, lq, gust_t0,
                         gust_dir, p_start, duration):
    """Vehicle ``i``'s command cap (battery sag) and wind velocity this period,
    written into its parameter row; its turbulence one period on."""
    if sag_on:
        frac = math.sqrt(max(1.0 - sag[i] * (local_tick[i] / hz), 0.0))
        P2[i, dyn.P_PWM_CAP] = (rpm_full * frac - rpm_b) / rpm_a
    if air_on:
        t0, t1, t2 = dryden_output_one(i, lon, lat, c)
        g0, g1 = gust_one(i, gust_peak[i], keys[i], local_step[i], local_step[i] * dt_c,
                          gust_t0, gust_dir, p_start, duration)
        sd = wind[i, 3]
        P2[i, dyn.P_WX] = wind[i, 0] + sd * t0 + g0
        P2[i, dyn.P_WY] = wind[i, 1] + sd * t1 + g1
        P2[i, dyn.P_WZ] = wind[i, 2] + sd * t2
        dryden_advance_one(i, lon, lat, keys[i], local_step[i], a1, b1, ad, lq)


@njit(cache=True, parallel=True)
def _air_and_battery_parallel(chunk, P2, local_tick, local_step, hz, dt_c, sag_on, air_on, sag,
                              rpm_full, rpm_a, rpm_b, wind, gust_peak, keys, lon, lat, c, a1, b1,
                              ad, lq, gust_t0, gust_dir, p_start, duration):
    n = P2.shape[0]
    for b in prange((n + chunk - 1) // chunk):  # whole rows a task: one reference count each
        _air_and_battery_rows(b * chunk, min(n, (b + 1) * chunk), P2, local_tick, local_step, hz,
                              dt_c, sag_on, air_on, sag, rpm_full, rpm_a, rpm_b, wind, gust_peak,
                              keys, lon, lat, c, a1, b1, ad, lq, gust_t0, gust_dir, p_start,
                              duration)


@leaf
def _air_and_battery_rows(lo, hi, P2, local_tick, local_step, hz, dt_c, sag_on, air_on, sag,
                          rpm_full, rpm_a, rpm_b, wind, gust_peak, keys, lon, lat, c, a1, b1, ad,
                          lq, gust_t0, gust_dir, p_start, duration):
    for i in range(lo, hi):
        _air_and_battery_one(i, P2, local_tick, local_step, hz, dt_c, sag_on, air_on, sag,
                             rpm_full, rpm_a, rpm_b, wind, gust_peak, keys, lon, lat, c, a1, b1,
                             ad, lq, gust_t0, gust_dir, p_start, duration)


@row
def _radio_one(i, sp, keys, local_tick, local_step, lat, reach, loss, last_arr, rx_t, rx_sp, ev_n,
               ev_tick, ev_sp, tpc):
    """Send vehicle ``i``'s setpoint: its arrival (latency, jitter, in order) or its loss;
    the arrivals due in this period as the kernel's events (module doc)."""
    q = rx_t.shape[1]
    k = stream_key(keys[i], _S_RADIO)
    c = local_step[i]
    lt = local_tick[i]
    jitter = min(int(uniform_at(k, 2 * c) * (reach[i] + 1)), reach[i])
    arrive = max(lt + lat[i] + jitter, last_arr[i])
    slot = c % q
    if uniform_at(k, 2 * c + 1) < loss[i]:
        rx_t[i, slot] = -1
    else:
        rx_t[i, slot] = arrive
        last_arr[i] = arrive
    for j in range(4):
        rx_sp[i, slot, j] = sp[i, j]
    e = 0
    for back in range(q - 1, -1, -1):  # oldest send first: in order
        if c - back < 0:
            continue
        s = slot - back  # (c - back) % q, as back < q
        if s < 0:
            s += q
        t = rx_t[i, s]
        if lt <= t < lt + tpc:
            ev_tick[i, e] = t - lt
            for j in range(4):
                ev_sp[i, e, j] = rx_sp[i, s, j]
            e += 1
            rx_t[i, s] = -1
    ev_n[i] = e


@njit(cache=True, parallel=True)
def _radio_parallel(chunk, sp, keys, local_tick, local_step, lat, reach, loss, last_arr, rx_t,
                    rx_sp, ev_n, ev_tick, ev_sp, tpc):
    n = sp.shape[0]
    for b in prange((n + chunk - 1) // chunk):  # whole rows a task: one reference count each
        _radio_rows(b * chunk, min(n, (b + 1) * chunk), sp, keys, local_tick, local_step, lat,
                    reach, loss, last_arr, rx_t, rx_sp, ev_n, ev_tick, ev_sp, tpc)


@leaf
def _radio_rows(lo, hi, sp, keys, local_tick, local_step, lat, reach, loss, last_arr, rx_t, rx_sp,
                ev_n, ev_tick, ev_sp, tpc):
    for i in range(lo, hi):
        _radio_one(i, sp, keys, local_tick, local_step, lat, reach, loss, last_arr, rx_t,
                   rx_sp, ev_n, ev_tick, ev_sp, tpc)


@row
def _sense_one(i, obs, keys, step, sa, sb, sg, sp, pdrop, bias, pos_obs, p1, p2, t1, t2, frames,
               vel, bias_a, dt_c, differenced, tau):
    """The observation of vehicle ``i`` at its control step (module doc), in place."""
    root = math.sqrt(1.0 - bias_a * bias_a)
    c = step[i]
    key = keys[i]
    # twelve normals of this step: bias drift, attitude, gyro, position (three each)
    bk = block_key(stream_key(key, _S_SENSE), c)
    for j in range(3):
        if c > 0:  # the bias drifts one period (not at the first pose)
            bias[i, j] = bias_a * bias[i, j] + root * sb[i] * normal_in_block(bk, j)
        obs[i, _ATT0 + j] += sa[i] * normal_in_block(bk, 3 + j) + bias[i, j]
        obs[i, _RATE0 + j] += sg[i] * normal_in_block(bk, 6 + j)
    lost = uniform_at(stream_key(key, _S_DROP), c) < pdrop[i]
    fresh = c == 0 or not lost
    for j in range(3):
        m = obs[i, _POS0 + j] + sp[i] * normal_in_block(bk, 9 + j)
        if fresh:
            pos_obs[i, j] = m
        obs[i, _POS0 + j] = pos_obs[i, j]
    if not differenced:
        return
    t = c * dt_c
    if c == 0:  # the first pose starts the difference
        for j in range(3):
            p1[i, j] = pos_obs[i, j]
            vel[i, j] = 0.0
        t1[i] = 0.0
        frames[i] = 1
    elif fresh and t > t1[i]:
        h1 = t - t1[i]
        a = h1 / (tau + h1)
        two = frames[i] >= 2  # else a first-order difference (the second pose)
        c0, c1, c2 = backward_difference_weights(h1, t1[i] - t2[i] if two else h1)
        for j in range(3):
            m = pos_obs[i, j]
            raw = c0 * m - c1 * p1[i, j] + c2 * p2[i, j] if two else (m - p1[i, j]) / h1
            vel[i, j] += a * (raw - vel[i, j])
            p2[i, j] = p1[i, j]
            p1[i, j] = m
        t2[i] = t1[i]
        t1[i] = t
        frames[i] = min(frames[i] + 1, 2)
    for j in range(3):
        obs[i, _VEL0 + j] = vel[i, j]


@njit(cache=True, parallel=True)
def _sense_parallel(chunk, obs, keys, step, sa, sb, sg, sp, pdrop, bias, pos_obs, p1, p2, t1, t2,
                    frames, vel, bias_a, dt_c, differenced, tau):
    n = obs.shape[0]
    for b in prange((n + chunk - 1) // chunk):  # whole rows a task: one reference count each
        _sense_rows(b * chunk, min(n, (b + 1) * chunk), obs, keys, step, sa, sb, sg, sp, pdrop,
                    bias, pos_obs, p1, p2, t1, t2, frames, vel, bias_a, dt_c, differenced, tau)


@leaf
def _sense_rows(lo, hi, obs, keys, step, sa, sb, sg, sp, pdrop, bias, pos_obs, p1, p2, t1, t2,
                frames, vel, bias_a, dt_c, differenced, tau):
    for i in range(lo, hi):
        _sense_one(i, obs, keys, step, sa, sb, sg, sp, pdrop, bias, pos_obs, p1, p2, t1, t2,
                   frames, vel, bias_a, dt_c, differenced, tau)
