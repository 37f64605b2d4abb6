"""Step responses (core.response): the sampled response, its metrics and its checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agiletrack.core.errors import ConfigError
from agiletrack.core.presets import CURRENT, LEGACY_2015, THESIS
from agiletrack.core.response import StepAxis, StepResponse, step_response


def synthetic(y_of_t, amplitude=2.0, t_end_s=10.0, dt_s=1e-3) -> StepResponse:
    t = np.arange(0.0, t_end_s + dt_s / 2, dt_s)
    return StepResponse(firmware=THESIS, axis=StepAxis.ROLL, amplitude=amplitude, t_s=t,
                        value=amplitude * y_of_t(t))


def test_metrics_of_a_first_order_lag():
    tau = 0.2
    r = synthetic(lambda t: 1.0 - np.exp(-t / tau))
    m = r.metrics()
    assert m["t63_s"] == pytest.approx(-tau * math.log(0.37), abs=1e-5)
    assert m["t90_s"] == pytest.approx(tau * math.log(10.0), abs=1e-5)
    assert m["overshoot_pct"] == 0.0
    assert m["peak"] == pytest.approx(2.0, rel=1e-12) and m["value_at_end"] == m["peak"]
    tau1, tau2 = r.lag_moments()
    assert tau1 == pytest.approx(tau, rel=1e-4) and tau2 == pytest.approx(0.0, abs=1e-5)


def test_lag_moments_of_a_second_order_lag():
    tau = 0.1  # 1 / (tau s + 1)^2: tau1 = 2 tau, tau2 = tau^2
    r = synthetic(lambda t: 1.0 - (1.0 + t / tau) * np.exp(-t / tau))
    tau1, tau2 = r.lag_moments()
    assert tau1 == pytest.approx(2 * tau, rel=1e-4) and tau2 == pytest.approx(tau * tau, rel=1e-3)


def test_metrics_of_an_overshoot_a_negative_step_and_no_crossing():
    r = synthetic(lambda t: 1.0 - np.exp(-t) * np.cos(5.0 * t), amplitude=-3.0)
    m = r.metrics()
    assert m["peak"] < -3.0  # the largest value in the step's direction
    assert m["overshoot_pct"] == pytest.approx(100.0 * (m["peak"] / -3.0 - 1.0))
    assert 0.0 < m["t63_s"] < m["t90_s"]
    slow = synthetic(lambda t: 0.5 * (1.0 - np.exp(-t)))
    assert slow.metrics()["t63_s"] is None and slow.crossing_s(0.4) is not None


def test_crossing_interpolates_between_samples():
    t = np.array([0.0, 1.0, 2.0])
    r = StepResponse(firmware=THESIS, axis=StepAxis.ROLL, amplitude=1.0, t_s=t,
                     value=np.array([0.0, 0.5, 1.0]))
    assert r.crossing_s(0.75) == pytest.approx(1.5)
    assert r.crossing_s(0.0) == 0.0


@pytest.mark.parametrize(("axis", "amplitude", "unit"),
                         [("roll", 10.0, "deg"), ("pitch", -8.0, "deg"),
                          ("yawrate", 90.0, "deg/s")])
def test_step_response_samples_every_physics_tick_in_the_setpoints_convention(
        axis, amplitude, unit):
    r = step_response("thesis", axis, amplitude, duration_s=0.5)
    assert r.unit == unit and r.axis is StepAxis(axis) and r.firmware is THESIS
    assert r.t_s.shape == r.value.shape == (251,)  # 0.5 s at 500 Hz, and t = 0
    assert np.allclose(np.diff(r.t_s), 1.0 / 500) and r.t_s[0] == 0.0 and r.value[0] == 0.0
    # the response follows the step in its own sign (cflib's yaw rate clockwise-positive)
    assert r.value[-1] / amplitude > 0.5


def test_step_response_of_each_preset_at_its_own_rate():
    assert step_response(CURRENT, "roll", 5.0, duration_s=0.2).t_s.shape == (201,)
    assert step_response(LEGACY_2015, "roll", 5.0, duration_s=0.2).t_s.shape == (101,)


def test_roll_step_figures_of_each_preset():
    # a 10 deg roll step from hover, sampled every physics tick: the figures the firmware
    # page reports; the thesis model's are those of the first model
    want = {"thesis": (0.234, 0.452), "legacy-2015": (0.257, 0.526),
            "current": (0.151, 0.304)}
    m = {name: step_response(name, "roll", 10.0).metrics() for name in want}
    for name, (t63, t90) in want.items():
        assert m[name]["t63_s"] == pytest.approx(t63, abs=0.001), name
        assert m[name]["t90_s"] == pytest.approx(t90, abs=0.001), name
    # legacy-2015 against a compiled copy of the 2015.08.1 controller flying this plant,
    # 0.260 / 0.530 s at a coarser sampling
    assert m["legacy-2015"]["t63_s"] == pytest.approx(0.260, abs=0.005)
    assert m["legacy-2015"]["t90_s"] == pytest.approx(0.530, abs=0.005)


def test_thesis_roll_step_is_odd_in_the_amplitude():
    up = step_response("thesis", "roll", 10.0, duration_s=1.0)
    down = step_response("thesis", "roll", -10.0, duration_s=1.0)
    assert np.allclose(up.value, -down.value, rtol=0, atol=1e-9)
    assert up.metrics()["t63_s"] == pytest.approx(down.metrics()["t63_s"], abs=1e-9)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"amplitude": 0.0}, "amplitude"),
    ({"amplitude": math.nan}, "amplitude"),
    ({"amplitude": 46.0}, "amplitude"),
    ({"amplitude": True}, "amplitude"),
    ({"amplitude": "10"}, "amplitude"),
    ({"duration_s": 0.0}, "duration_s"),
    ({"duration_s": 31.0}, "duration_s"),
    ({"duration_s": math.inf}, "duration_s"),
    ({"axis": "yaw"}, "axis: unknown variant"),
    ({"firmware": "legacy"}, "firmware: unknown variant"),
])
def test_bad_input_is_a_config_error(kwargs, match):
    args = {"firmware": "thesis", "axis": "roll", "amplitude": 10.0} | kwargs
    duration = args.pop("duration_s", 0.1)
    with pytest.raises(ConfigError, match=match):
        step_response(args["firmware"], args["axis"], args["amplitude"], duration_s=duration)


def test_a_yaw_rate_step_may_exceed_the_angle_limit():
    step_response("thesis", "yawrate", 200.0, duration_s=0.05)  # deg/s: within +-720
    with pytest.raises(ConfigError, match="720"):
        step_response("thesis", "yawrate", 800.0, duration_s=0.05)
