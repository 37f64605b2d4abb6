"""Closed-loop evaluation, metrics, and the pid baseline."""

import numpy as np
import pytest

from agiletrack.control import Controller, make_controller
from agiletrack.core.params import CRAZYFLIE
from agiletrack.core.sim import SimConfig
from agiletrack.core.state import POS
from agiletrack.experiments.runner import ClosedLoop, run_batch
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
    err = res.recording["state"][:, 0, POS] - res.recording["ref_pos_m"][:, 0]
    assert np.max(np.linalg.norm(err, axis=1)) < 1e-3


def test_pid_recovers_from_an_offset():
    res = run_batch(make_controller("pid"), [hover_trajectory(duration_s=10.0)], record=[0],
                    start_offset_m=[0.05, -0.05, 0.05])
    err = res.recording["state"][-1, 0, POS] - res.recording["ref_pos_m"][-1, 0]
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


def _drive(loop, trajs, record=None):
    """Drive a ClosedLoop as run_batch does, one sample at a time; the true state
    ``(T, N, 12)`` after every measurement and the result."""
    loop.reset(trajs, record=record)
    dt = loop.dt_s
    states = []
    for k in range(loop.n_samples):
        r = np.stack([tr.evaluate_all(tr.t_start_s + k * dt)[0] for tr in trajs])
        loop.measure(k, r)
        states.append(loop.sim.state.copy())
        if k == loop.n_samples - 1:
            break
        loop.step(k * dt, r)
    return np.stack(states), loop.result()


@pytest.mark.parametrize("name", ["pid", "geometric"])
def test_closed_loop_batch_of_n_equals_n_runs_of_one_bit_for_bit(name):
    # 9 vehicles: the batch takes the threaded kernel, one vehicle the serial one.
    # (lqr and lqi are left out: their gain products go through BLAS, whose
    # summation order depends on the batch size; the loop itself adds no coupling.)
    trajs = thesis_suite(9, first_seed=20)
    batch_x, batch = _drive(ClosedLoop(make_controller(name)), trajs, record=[2, 5])
    for i in (2, 5, 8):
        one_x, one = _drive(ClosedLoop(make_controller(name)), [trajs[i]], record=[0])
        t = one_x.shape[0]
        assert np.array_equal(one_x[:, 0], batch_x[:t, i])
        for key in batch.rms:
            assert one.rms[key][0] == batch.rms[key][i], key
        for field in ("pos_rms_cm", "max_pos_error_cm", "crashed", "out_of_bounds",
                      "ref_peak_accel_m_s2", "ref_peak_speed_m_s"):
            assert getattr(one, field)[0] == getattr(batch, field)[i], field
        if i in (2, 5):
            j = [2, 5].index(i)
            for key in ("state", "ref_pos_m", "ref_vel_m_s"):
                assert np.array_equal(one.recording[key][:, 0], batch.recording[key][:t, j]), key
            # the last sample of a run alone has no command: there, the setpoint in force
            assert np.array_equal(one.recording["setpoint"][:-1, 0],
                                  batch.recording["setpoint"][:t - 1, j])


def test_run_batch_is_the_closed_loop_sampled_in_chunks():
    # run_batch samples the reference 100 steps at a time; by hand, one at a time
    trajs = thesis_suite(3, first_seed=40)
    _, by_hand = _drive(ClosedLoop(make_controller("lqi")), trajs, record=[0, 1, 2])
    res = run_batch(make_controller("lqi"), trajs, record=[0, 1, 2])
    for key in res.rms:
        assert np.array_equal(res.rms[key], by_hand.rms[key]), key
    assert np.array_equal(res.max_pos_error_cm, by_hand.max_pos_error_cm)
    for key in ("state", "ref_pos_m", "ref_vel_m_s", "setpoint", "t_s"):
        assert np.array_equal(res.recording[key], by_hand.recording[key]), key
    assert res.control_ms.shape == by_hand.control_ms.shape


def test_closed_loop_records_the_setpoint_in_force_at_the_last_sample():
    traj = hover_trajectory((1.0, 1.0, 1.0), 0.5)
    loop = ClosedLoop(make_controller("pid"))
    _, res = _drive(loop, [traj], record=[0])
    assert np.array_equal(res.recording["setpoint"][-1], loop.sim.setpoint)
    assert res.control_ms.shape == (loop.n_samples - 1,)


class _Watcher(Controller):
    """Hovers; keeps each call's ``ref.active``."""

    name = "watcher"

    def reset(self, n, config, trajectories=None):
        from agiletrack.core.setpoints import AltitudeHold
        self.hold = AltitudeHold(n, dt_s=config.control_dt_s)
        self.seen = []

    def __call__(self, state, ref):
        from agiletrack.core.setpoints import from_attitude_altitude
        self.seen.append(None if ref.active is None else ref.active.copy())
        z = np.zeros(state.shape[0])
        return from_attitude_altitude(z, z, state, self.hold, ref.pos_m[:, 2], ref.vel_m_s[:, 2],
                                      ref.acc_m_s2[:, 2])


def test_skip_finished_marks_vehicles_past_their_span_inactive_but_recorded_ones():
    trajs = [hover_trajectory(duration_s=d) for d in (0.5, 1.0, 0.3)]
    w = _Watcher()
    run_batch(w, trajs)
    assert all(a is None for a in w.seen)  # by default every vehicle counts
    run_batch(w, trajs, skip_finished=True, record=[2])
    act = np.array(w.seen)  # (steps, 3): the step from sample k counts while k < last sample
    assert act.shape == (100, 3)
    assert act[:49, 0].all() and not act[50:, 0].any()
    assert act[:, 1].all()  # the longest span
    assert act[:, 2].all()  # recorded: kept active past its span


def test_skip_finished_changes_no_metric_of_cem():
    from agiletrack.core.plant import REALISTIC
    trajs = thesis_suite(6, first_seed=20030)  # spans of different lengths
    cfg = SimConfig(plant=REALISTIC)
    a = run_batch(make_controller("cem"), trajs, cfg, seed=3)
    b = run_batch(make_controller("cem"), trajs, cfg, seed=3, skip_finished=True)
    for key in a.rms:
        assert np.array_equal(a.rms[key], b.rms[key])
    for f in ("pos_rms_cm", "max_pos_error_cm", "crashed", "out_of_bounds"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
