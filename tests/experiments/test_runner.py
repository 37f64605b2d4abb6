"""Closed-loop evaluation, metrics, and the pid baseline."""

import numpy as np
import pytest

from agiletrack.control import Controller, make_controller
from agiletrack.core.params import CRAZYFLIE
from agiletrack.core.sim import SimConfig
from agiletrack.experiments.runner import run_batch
from agiletrack.reference.trajectory import hover_trajectory, thesis_suite


class OpenLoopHover(Controller):
    """Ignores the reference: holds the hover setpoint."""
    name = "openloop"

    def reset(self, n, config, trajectories=None):
        self.n = n

    def __call__(self, state, ref):
        sp = np.zeros((self.n, 4))
        sp[:, 3] = CRAZYFLIE.hover_pwm
        return sp


def test_metrics_against_a_hand_computed_case():
    # the vehicle hovers (open loop) 10 cm behind and 5 cm right of a hover reference
    traj = hover_trajectory((1.0, 1.0, 1.0), 2.0)
    res = run_batch(OpenLoopHover(), [traj, traj], start_offset_m=[[0, 0, 0], [-0.10, 0.05, 0]])
    assert res.pos_rms_cm[0] < 1e-9
    assert res.rms["x_cm"][1] == pytest.approx(10.0, abs=1e-9)
    assert res.rms["y_cm"][1] == pytest.approx(5.0, abs=1e-9)
    assert res.rms["vx_cm_s"][1] < 1e-9 and res.rms["z_cm"][1] < 1e-9
    assert res.pos_rms_cm[1] == pytest.approx(np.hypot(10.0, 5.0), abs=1e-9)
    assert res.max_pos_error_cm[1] == pytest.approx(np.hypot(10.0, 5.0), abs=1e-9)
    m = res.run_metrics(1)
    assert set(m) >= {"controller", "n_runs", "rms", "max_pos_error_cm", "crashed",
                      "out_of_bounds", "ref_peak_accel_m_s2", "ref_peak_speed_m_s",
                      "control_ms"}
    assert set(m["rms"]) == {"x_cm", "y_cm", "z_cm", "vx_cm_s", "vy_cm_s", "vz_cm_s", "pos_cm"}
    s = res.summary()
    assert s["n_runs"] == 2 and s["rms"]["x_cm"] == pytest.approx(5.0, abs=1e-9)


def test_pid_holds_a_hover_reference_within_1_mm():
    res = run_batch(make_controller("pid"), [hover_trajectory()], record=[0])
    err = res.recording["state"][:, 0, :3] - res.recording["ref_pos_m"][:, 0]
    assert np.max(np.linalg.norm(err, axis=1)) < 1e-3


def test_pid_recovers_from_an_offset():
    res = run_batch(make_controller("pid"), [hover_trajectory(duration_s=10.0)], record=[0],
                    start_offset_m=[0.05, -0.05, 0.05])
    err = res.recording["state"][-1, 0, :3] - res.recording["ref_pos_m"][-1, 0]
    assert np.linalg.norm(err) < 1e-3


def test_batched_equals_looped_for_pid():
    trajs = thesis_suite(12, first_seed=3)
    batch = run_batch(make_controller("pid"), trajs)
    for i in (0, 7, 11):
        one = run_batch(make_controller("pid"), [trajs[i]])
        for k in batch.rms:
            assert one.rms[k][0] == batch.rms[k][i], k
        assert one.max_pos_error_cm[0] == batch.max_pos_error_cm[i]


def test_halving_the_physics_step_changes_rms_by_under_1_percent():
    trajs = thesis_suite(4, first_seed=10)
    r = {hz: run_batch(make_controller("pid"), trajs, SimConfig(physics_hz=hz)).pos_rms_cm
         for hz in (500, 1000)}
    rel = np.abs(r[1000] - r[500]) / r[1000]
    assert np.all(rel < 0.01), rel


def test_crash_is_reported_not_raised():
    class Off(OpenLoopHover):
        name = "off"

        def __call__(self, state, ref):
            return np.zeros((self.n, 4))
    res = run_batch(Off(), [hover_trajectory(duration_s=3.0)])
    assert res.crashed[0] and res.run_metrics(0)["crashed"] is True
    assert res.summary()["crashed"] == 1


def test_unknown_controller_lists_the_choices():
    with pytest.raises(ValueError, match="pid"):
        make_controller("nope")
