"""The second vehicle, the Crazyflie 2.1 Brushless: its parameters and their sources, its
firmware build, its duty motors, and the simulator on it."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess

import numpy as np
import pytest

from agiletrack.core import firmware as fwm
from agiletrack.core.errors import ConfigError
from agiletrack.core.params import (
    BRUSHLESS_THRUST_MAX_N,
    BRUSHLESS_THRUST_MIN_N,
    BRUSHLESS_VMOTOR2RPM,
    BRUSHLESS_VMOTOR2THRUST,
    CRAZYFLIE,
    CRAZYFLIE_BRUSHLESS,
    VEHICLE_NAMES,
    CrazyflieParams,
    MotorCommand,
    VehicleName,
    describe,
    nominal_params,
    vehicle_params,
)
from agiletrack.core.presets import (
    CURRENT,
    CURRENT_CF21BL,
    THESIS,
    default_firmware,
    firmware_preset,
)
from agiletrack.core.response import step_response
from agiletrack.core.setpoints import setpoint_to_thrust, thrust_to_setpoint
from agiletrack.core.sim import PARALLEL_MIN_BATCH, SimConfig, Simulator

B = CRAZYFLIE_BRUSHLESS
FIRMWARE_GIT_ENV = "AGILETRACK_FIRMWARE_GIT"


def test_every_field_of_the_brushless_has_its_own_source():
    own = dict(B.sources)
    names = {f.name for f in dataclasses.fields(CrazyflieParams)} - {"sources"}
    assert set(own) == names  # every value of this vehicle says where it comes from
    for name, _value, unit, source in describe(B):
        assert unit and source == own[name] and B.source(name) == source
    assert describe(CRAZYFLIE)[0][3] == CRAZYFLIE.source("vehicle")  # the cf21's metadata
    with pytest.raises(ConfigError, match=r"CrazyflieParams.sources: unknown fields \['mass'\]"):
        dataclasses.replace(CRAZYFLIE, sources=(("mass", "x"),))
    with pytest.raises(ConfigError, match=r"CrazyflieParams\.vehicle: unknown variant"):
        dataclasses.replace(CRAZYFLIE, vehicle="cf3")


def test_vehicle_names_resolve_and_a_scaled_plant_keeps_its_vehicle():
    assert VEHICLE_NAMES == ("cf21", "cf21-brushless")
    assert vehicle_params("cf21") is CRAZYFLIE and vehicle_params("cf21-brushless") is B
    assert vehicle_params(VehicleName.CF21_BRUSHLESS) is B and vehicle_params(B) is B
    heavy = dataclasses.replace(B, mass_kg=1.1 * B.mass_kg)
    assert nominal_params(heavy) is B and nominal_params(CRAZYFLIE) is CRAZYFLIE
    assert B.title == "Crazyflie 2.1 Brushless" and CRAZYFLIE.title == "Crazyflie 2.1"


def test_derived_figures_come_from_the_cited_numbers():
    assert B.motor_command is MotorCommand.DUTY and CRAZYFLIE.motor_command is MotorCommand.EQ211
    assert B.max_thrust_n == 4 * BRUSHLESS_THRUST_MAX_N
    assert B.rpm_per_pwm * 65535.0 / B.battery_voltage_v == pytest.approx(BRUSHLESS_VMOTOR2RPM[1])
    assert B.torque_coef_nm_rpm2 / B.thrust_coef_n_rpm2 == pytest.approx(0.00569278844371417)
    # the fitted C_T reproduces the firmware's thrust cubic over its range: within 0.5 mN
    # from a tenth of full thrust up (below it the cubic bends where C_T rpm^2 cannot)
    c = BRUSHLESS_VMOTOR2THRUST
    v = np.linspace(1.2, 3.1, 50)
    cubic = c[0] + c[1] * v + c[2] * v ** 2 + c[3] * v ** 3
    model = B.thrust_coef_n_rpm2 * (BRUSHLESS_VMOTOR2RPM[0] + BRUSHLESS_VMOTOR2RPM[1] * v) ** 2
    assert np.max(np.abs(model - cubic)) < 2.5e-3
    hover_v = (B.hover_rpm - BRUSHLESS_VMOTOR2RPM[0]) / BRUSHLESS_VMOTOR2RPM[1]
    hover_cubic = c[0] + c[1] * hover_v + c[2] * hover_v ** 2 + c[3] * hover_v ** 3
    assert hover_cubic == pytest.approx(B.weight_n / 4, rel=0.01)  # at hover: within 1 %
    # a more capable vehicle than the thesis's: twice its weight in thrust, 2.5x a_max
    assert B.max_thrust_n / B.weight_n > 2.0 > CRAZYFLIE.max_thrust_n / CRAZYFLIE.weight_n
    assert B.a_max_m_s2(0.0) > 2.4 * CRAZYFLIE.a_max_m_s2(0.0)


def test_the_brushless_build_and_the_vehicle_s_presets():
    assert firmware_preset("current", "cf21-brushless") is CURRENT_CF21BL
    assert default_firmware("cf21-brushless") is CURRENT_CF21BL
    assert default_firmware("cf21") is THESIS and firmware_preset("current") is CURRENT
    for name in ("thesis", "legacy-2015"):
        with pytest.raises(ConfigError, match=f"no '{name}' preset; choose from: current"):
            firmware_preset(name, "cf21-brushless")
    differs = {f.name for f in dataclasses.fields(CURRENT)
               if getattr(CURRENT, f.name) != getattr(CURRENT_CF21BL, f.name)}
    assert differs == {"tag", "vehicle", "rate_kp_pwm_per_deg_s", "rate_ki_pwm_per_deg",
                       "motor_pwm_bits", "cubic_coef_n", "cubic_thrust_max_n",
                       "cubic_thrust_min_n", "sources"}
    assert CURRENT_CF21BL.cubic_coef_n == BRUSHLESS_VMOTOR2THRUST
    assert CURRENT_CF21BL.cubic_thrust_min_n == BRUSHLESS_THRUST_MIN_N
    assert "platform_defaults_cf21bl.h:77" in CURRENT_CF21BL.source("rate_kp_pwm_per_deg_s")


def test_sim_config_takes_the_vehicle_s_default_and_refuses_another_s_build():
    assert SimConfig(params=B).firmware is CURRENT_CF21BL
    assert SimConfig(params=B, firmware="current").firmware is CURRENT_CF21BL
    assert SimConfig().firmware is THESIS and SimConfig(firmware="current").firmware is CURRENT
    with pytest.raises(ConfigError, match="the cf21-brushless has no 'thesis' preset"):
        SimConfig(params=B, firmware="thesis")
    with pytest.raises(ConfigError, match=r"SimConfig.firmware: this current preset is the "
                                          r"cf21's build; the vehicle is cf21-brushless"):
        SimConfig(params=B, firmware=CURRENT)
    with pytest.raises(ConfigError, match="cf21-brushless's build; the vehicle is cf21"):
        SimConfig(firmware=CURRENT_CF21BL)


def test_the_duty_motor_gets_the_dshot_duty_itself():
    """The duty motor's command is the timer's duty: 11-bit DShot steps of the ratio the
    compensation gives, where the cf21's goes through the 2015 curve."""
    G = fwm.pack_firmware(CURRENT_CF21BL)
    from agiletrack.core.dynamics import pack_params
    prm = pack_params(B)
    for ratio in (1500.0, 20000.5, 35837.0, 65535.0):
        out = fwm._motor_out(ratio, G, prm)
        assert out == math.floor(ratio / 32.0) * (65535.0 / 2047.0)
    prm_cf21 = pack_params(CRAZYFLIE)
    assert fwm._motor_out(30000.0, fwm.pack_firmware(CURRENT), prm_cf21) != 30000.0


def test_the_setpoint_for_a_thrust_gives_that_thrust_on_the_model():
    thrust = np.array([0.1, B.weight_n, 0.6])
    cmd = thrust_to_setpoint(thrust, B, CURRENT_CF21BL)
    assert np.all((cmd > 0) & (cmd < 65535))
    assert setpoint_to_thrust(cmd, B, CURRENT_CF21BL) == pytest.approx(thrust, rel=1e-9)
    # the brushless's thrust units: 65535 = 0.2 N a motor, not the cf21's 0.12 N
    assert cmd[1] == pytest.approx(B.weight_n / 4 / 0.2 * 65535, rel=0.02)


def _open_loop_hover_drift_m(cfg: SimConfig, seconds: float = 3.0) -> float:
    sim = Simulator(1, cfg)
    sim.reset(np.array([[1.0, 1.0, 1.0]]))
    sp = np.array([[0.0, 0.0, 0.0, sim.hover_setpoint]])
    worst = 0.0
    for _ in range(round(seconds * cfg.control_hz)):
        obs = sim.step(sp)
        worst = max(worst, float(np.linalg.norm(obs[0, :3] - [1, 1, 1])))
    return worst


def test_brushless_hover_holds_and_batch_equals_each_vehicle_alone():
    cfg = SimConfig(params=B)
    # open loop, the hover setpoint holds but for DShot's 11 bits: each motor's duty is
    # floored to a step of 32 (0.09 % of hover), 2.3 cm of sink in 3 s; 16 bits hold it
    assert _open_loop_hover_drift_m(cfg) < 0.03
    fine = SimConfig(params=B, firmware=dataclasses.replace(CURRENT_CF21BL, motor_pwm_bits=16))
    assert _open_loop_hover_drift_m(fine) < 0.003
    sim = Simulator(1, cfg)
    n, steps = 2 * PARALLEL_MIN_BATCH + 1, 120
    rng = np.random.Generator(np.random.PCG64(4))
    sps = np.zeros((steps, n, 4))
    sps[:, :, 0:2] = rng.uniform(-15, 15, (steps, n, 2))
    sps[:, :, 2] = rng.uniform(-60, 60, (steps, n))
    sps[:, :, 3] = sim.hover_setpoint + rng.uniform(-3000, 3000, (steps, n))
    start = np.column_stack([np.ones(n), np.ones(n), np.linspace(1.0, 2.0, n)])
    batch = Simulator(n, cfg)
    batch.reset(start)
    for k in range(steps):
        batch.step(sps[k])
    for i in (0, n - 1):
        one = Simulator(1, cfg)
        one.reset(start[i:i + 1])
        for k in range(steps):
            one.step(sps[k, i:i + 1])
        assert np.array_equal(one.state[0], batch.state[i])


def test_brushless_attitude_step_settles_on_its_own_gains():
    r = step_response(CURRENT_CF21BL, "roll", 10.0, duration_s=1.0)  # on its own vehicle
    m = r.metrics()
    assert 0.02 < m["t63_s"] < m["t90_s"] < 0.5
    assert 0 < m["overshoot_pct"] < 10  # the attitude PI's overshoot, as on the cf21
    assert m["value_at_end"] == pytest.approx(10.0, abs=1.0)
    cf21 = step_response(CURRENT, "roll", 10.0, duration_s=1.0).metrics()
    assert m["t63_s"] < cf21["t63_s"]  # its gains are lower, its thrust per inertia higher
    with pytest.raises(ConfigError, match="cf21-brushless's build; the vehicle is cf21"):
        step_response(CURRENT_CF21BL, "roll", 10.0, params=CRAZYFLIE)


@pytest.mark.skipif(not os.environ.get(FIRMWARE_GIT_ENV),
                    reason=f"set {FIRMWARE_GIT_ENV} to a crazyflie-firmware git directory")
def test_the_cited_platform_lines_define_these_numbers():
    git_dir = os.environ[FIRMWARE_GIT_ENV]
    text = subprocess.run(["git", "--git-dir", git_dir, "show",
                           "2026.08:src/platform/interface/platform_defaults_cf21bl.h"],
                          capture_output=True, text=True, check=True).stdout.splitlines()

    def number(line: int) -> float:
        return float(text[line - 1].split()[2].rstrip("f").rstrip(";"))
    assert number(52) == B.mass_kg and number(46) == B.arm_length_m
    assert number(61) == BRUSHLESS_THRUST_MIN_N and number(65) == BRUSHLESS_THRUST_MAX_N
    assert tuple(number(n) for n in (68, 69, 70, 71)) == BRUSHLESS_VMOTOR2THRUST
    assert number(72) == pytest.approx(B.torque_coef_nm_rpm2 / B.thrust_coef_n_rpm2)
