"""Closed-loop step responses of a firmware preset: hover, then a held setpoint step.

The vehicle hovers at rest (every integrator at zero); at t = 0 one field of the
radio setpoint steps to ``amplitude`` and is held, the thrust field at the
preset's hover value: roll or pitch angle [deg], or the yaw rate [deg/s, cflib's
clockwise-positive convention, as sent].  The response is sampled every physics
tick in the same convention as the setpoint (roll, our nose-down pitch, and the
clockwise yaw rate ``-r``).  These are what a check against the real firmware
compares (``agiletrack firmware step``), and what the trackers' inner-loop lead is
computed from (:func:`agiletrack.control.flatness.inner_loop_lag`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from agiletrack.core.checks import is_real, parse_enum
from agiletrack.core.errors import ConfigError
from agiletrack.core.params import CrazyflieParams, vehicle_params
from agiletrack.core.presets import FirmwarePreset, firmware_preset
from agiletrack.core.sim import SimConfig, Simulator
from agiletrack.core.state import PHI, THETA, R


class StepAxis(enum.Enum):
    ROLL = "roll"
    PITCH = "pitch"
    YAWRATE = "yawrate"


# setpoint field, state index, sign of the state in the setpoint's convention, unit, limit
_AXES = {StepAxis.ROLL: (0, PHI, 1.0, "deg", 45.0),
         StepAxis.PITCH: (1, THETA, 1.0, "deg", 45.0),
         StepAxis.YAWRATE: (2, R, -1.0, "deg/s", 720.0)}
MAX_DURATION_S = 30.0
START_ALTITUDE_M = 50.0  # high enough that a held tilt never reaches the ground


@dataclass(frozen=True)
class StepResponse:
    """One step response: ``t_s (K,)`` from 0, ``value (K,)`` in the setpoint's unit."""

    firmware: FirmwarePreset
    axis: StepAxis
    amplitude: float
    t_s: np.ndarray
    value: np.ndarray

    @property
    def unit(self) -> str:
        return _AXES[self.axis][3]

    def crossing_s(self, fraction: float) -> float | None:
        """First time the response reaches ``fraction`` of the step (linear between
        ticks), ``None`` if it never does."""
        y = self.value / self.amplitude
        hit = np.flatnonzero(y >= fraction)
        if hit.size == 0:
            return None
        k = int(hit[0])
        if k == 0:
            return float(self.t_s[0])
        y0, y1 = y[k - 1], y[k]
        t0, t1 = self.t_s[k - 1], self.t_s[k]
        return float(t0 + (fraction - y0) / (y1 - y0) * (t1 - t0))

    def metrics(self) -> dict:
        """``t63_s``, ``t90_s`` (``None`` if never reached), ``peak`` (largest value in
        the step's direction), ``overshoot_pct``, ``value_at_end``."""
        sign = 1.0 if self.amplitude > 0 else -1.0
        peak = float(self.value[np.argmax(sign * self.value)])
        return {"t63_s": self.crossing_s(0.63), "t90_s": self.crossing_s(0.90), "peak": peak,
                "overshoot_pct": 100.0 * max(peak / self.amplitude - 1.0, 0.0),
                "value_at_end": float(self.value[-1])}

    def lag_moments(self) -> tuple[float, float]:
        """``(tau1_s, tau2_s2)`` of the second-order model ``1 / (tau2 s^2 + tau1 s + 1)``
        with the same first two moments of the step error ``e = 1 - y``:
        ``tau1 = int e dt``, ``tau2 = tau1^2 - int t e dt`` (trapezoids)."""
        e = 1.0 - self.value / self.amplitude
        tau1 = float(np.trapezoid(e, self.t_s))
        m1 = float(np.trapezoid(self.t_s * e, self.t_s))
        return tau1, tau1 * tau1 - m1


def step_response(firmware, axis, amplitude: float, *, duration_s: float = 2.0,
                  params: CrazyflieParams | None = None) -> StepResponse:
    """The closed-loop response of ``firmware`` (a preset or its name) to a step of
    ``amplitude`` on ``axis`` (``"roll"``, ``"pitch"`` [deg] or ``"yawrate"``
    [deg/s]) held for ``duration_s`` from hover, on the plant ``params`` (default: the
    nominal vehicle the preset is built for)."""
    preset = firmware_preset(firmware)
    params = vehicle_params(preset.vehicle) if params is None else params
    ax = parse_enum(StepAxis, axis, "axis")
    field, index, sign, unit, limit = _AXES[ax]
    if not is_real(amplitude) or not math.isfinite(amplitude) or amplitude == 0 \
            or abs(amplitude) > limit:
        raise ConfigError(f"amplitude: must be a nonzero number within +-{limit:g} {unit} "
                          f"for {ax.value}, got {amplitude!r}")
    if not is_real(duration_s) or not 0 < duration_s <= MAX_DURATION_S:
        raise ConfigError(f"duration_s: must be in (0, {MAX_DURATION_S:g}] s, "
                          f"got {duration_s!r}")
    cfg = SimConfig(params=params, firmware=preset)
    sim = Simulator(1, cfg, parallel=False)
    sim.reset(np.array([[0.0, 0.0, START_ALTITUDE_M]]))
    sp = np.zeros((1, 4))
    sp[0, 3] = sim.hover_setpoint
    sp[0, field] = amplitude
    n_steps = math.ceil(duration_s * cfg.control_hz - 1e-9)
    values = [0.0]
    for _ in range(n_steps):
        _, log_x, _ = sim.step(sp, log=True)
        values.extend(sign * np.degrees(log_x[:, 0, index]))
    value = np.array(values)
    t = np.arange(value.shape[0]) * cfg.dt_s
    return StepResponse(firmware=preset, axis=ax, amplitude=float(amplitude), t_s=t, value=value)
