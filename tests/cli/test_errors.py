"""The command line's error contract, in process (``agiletrack.cli.main``): a
deliberate error (:class:`~agiletrack.core.errors.AgiletrackError`), a file error
(:class:`OSError`) or a usage error is one line and exit 2; anything else is a bug,
shown with its traceback and a request to report it, exit 3.  Library messages name
fields; the field-to-flag table turns them into the flag the user typed, and every
entry of it is checked against what the library really raises."""

from __future__ import annotations

from pathlib import Path

import click
import pytest

from agiletrack.cli import cli, main
from agiletrack.cli.errors import BUG_REPORT, EXIT_BAD_INPUT, EXIT_BUG, FIELD_FLAGS, user_message
from agiletrack.cli.options import LibraryDefault, LibraryOption, plant_config
from agiletrack.core.errors import AgiletrackError, ConfigError, MissingExtraError


def run_main(capsys, *argv) -> tuple[int, str, str]:
    """``main(argv)`` in process: (exit code, stdout, stderr)."""
    with pytest.raises(SystemExit) as e:
        main(list(argv))
    out, err = capsys.readouterr()
    return e.value.code, out, err


def one_error_line(code, err, expected_code) -> str:
    assert code == expected_code, err
    assert "Traceback" not in err
    lines = err.strip("\n").splitlines()
    assert len(lines) == 1 and lines[0].startswith("agiletrack: error: "), err
    return lines[0]


@pytest.fixture
def raising(monkeypatch):
    """``raising(exc)``: an ``agiletrack boom`` command that raises ``exc``."""
    def make(exc):
        @click.command("boom")
        def boom():
            raise exc
        monkeypatch.setitem(cli.commands, "boom", boom)
    return make


def test_a_comparison_past_the_bound_states_its_cost_and_asks_for_yes(capsys):
    code, _, err = run_main(capsys, "compare", "--n", "100000000", "--controllers", "pid")
    line = one_error_line(code, err, EXIT_BAD_INPUT)
    assert "--n" in line and "--yes" in line
    assert "100,000,000 runs x 1 trackers: about" in line and "min and" in line and "GiB" in line


def test_unwritable_outputs_are_refused_before_any_work(capsys, tmp_path):
    (tmp_path / "a-file").write_text("")
    for argv, flag in ((["compare", "--n", "5", "--out", "/proc/rep"], "--out"),
                       (["track", "--trajectory", "nope.json", "--log", "/proc/x.csv"], "--log"),
                       (["robustness", "--out", str(tmp_path / "a-file")], "--out"),
                       (["trajectory", "random", "--out", str(tmp_path)], "--out")):
        code, out, err = run_main(capsys, *argv)
        line = one_error_line(code, err, EXIT_BAD_INPUT)
        assert flag in line and out == "", (argv, line)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]  # no probe left behind


def test_fly_refuses_a_yaw_spline_turning_faster_than_its_envelope_allows(capsys, tmp_path):
    import numpy as np

    from agiletrack.reference.spline import Trajectory
    from agiletrack.reference.suites import thesis_trajectory
    tr = thesis_trajectory(0)
    n = tr.n_control_points
    fast = Trajectory(tr.knots_s, tr.control_points_m,
                      yaw_control_points_rad=np.linspace(0.0, 4.0, n), source="fast.json")
    fast.save(tmp_path / "fast.json")
    peak = float(np.degrees(np.abs(fast.yaw(np.linspace(fast.t_start_s, fast.t_end_s, 2001),
                                            1)).max()))
    argv = ["fly", "--uri", "udp://127.0.0.1:1", "--trajectory", str(tmp_path / "fast.json"),
            "--connect-timeout-s", "0.1", "--out", str(tmp_path / "o")]
    code, out, err = run_main(capsys, *argv, "--max-yawrate-deg-s", f"{peak / 0.75 - 5:.0f}")
    line = one_error_line(code, err, EXIT_BAD_INPUT)
    assert "turns at" in line and "--max-yawrate-deg-s" in line and out == "", line
    # with room for it, the same file passes the check (and fails later, at the connection)
    code, _, err = run_main(capsys, *argv, "--max-yawrate-deg-s", f"{peak / 0.75 + 5:.0f}")
    assert "turns at" not in err


BIG = "99999999999999999999"  # an integer to the parser, past every library's range


@pytest.mark.parametrize(("argv", "flag"), [
    (["swarm", "--n", BIG], "--n"),
    (["swarm", "--n", "2", "--min-gap", "inf"], "--min-gap"),
    (["train", "ppo", "--seed", "-1"], "--seed"),
    (["train", "ppo", "--seed", BIG], "--seed"),
    (["train", "ppo", "--n-envs", BIG], "--n-envs"),
    (["train", "ppo", "--nominal-steps", "-1"], "--nominal-steps"),
    (["train", "ppo", "--checkpoint-every-s", "nan"], "--checkpoint-every-s"),
    (["fly", "--uri", "udp://127.0.0.1:abc", "--trajectory", "t.json"], "--uri"),
    (["fly", "--uri", "udp://127.0.0.1:99999", "--trajectory", "t.json"], "--uri"),
    (["fly", "--uri", "udp://127.0.0.1:1", "--trajectory", "t.json", "--connect-timeout-s",
      "1e300"], "--connect-timeout-s"),
    (["sitl", "--spacing-m", "nan"], "--spacing-m"),
    (["sitl", "--summary", "/proc/x.json"], "--summary"),
    (["trajectory", "convert", "t.json", "--out", "x.json", "--time-scale", "nan"],
     "--time-scale"),
    (["trajectory", "convert", "t.json", "--out", "x.csv", "--to", "waypoints", "--dt", "inf"],
     "--dt"),
    (["trajectory", "scale", "t.json", "--out", "y.json", "--margin", "nan"], "--margin"),
], ids=lambda v: " ".join(v) if isinstance(v, list) else v)
def test_values_past_a_library_s_range_name_their_flag_before_any_work(argv, flag, capsys,
                                                                      tmp_path, monkeypatch):
    """Found by probing every option with 0, -1, NaN, inf, 1e300 and a 20-digit integer:
    these were tracebacks (exit 3) or lines naming no flag."""
    from agiletrack.reference.suites import thesis_trajectory
    monkeypatch.chdir(tmp_path)
    thesis_trajectory(0).save(tmp_path / "t.json")
    code, out, err = run_main(capsys, *argv, "--out", "o") if argv[0] in ("swarm", "train") \
        else run_main(capsys, *argv)
    line = one_error_line(code, err, EXIT_BAD_INPUT)
    assert flag in line and out == "", line
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------- error mapping
@pytest.mark.parametrize("exc", [
    AgiletrackError("t.json: trajectory: infeasible"),
    ConfigError("obstacle field: would cover the whole square"),
    MissingExtraError('training needs the \'train\' extra: pip install "agiletrack[train]"'),
], ids=["AgiletrackError", "ConfigError", "MissingExtraError"])
def test_a_deliberate_error_is_one_line_and_exit_2(exc, raising, capsys):
    raising(exc)
    code, out, err = run_main(capsys, "boom")
    assert one_error_line(code, err, EXIT_BAD_INPUT) == f"agiletrack: error: {exc}"
    assert out == ""


def test_a_multi_line_message_is_still_one_line(raising, capsys):
    raising(ConfigError("first\nsecond"))
    code, _, err = run_main(capsys, "boom")
    assert one_error_line(code, err, EXIT_BAD_INPUT) == "agiletrack: error: first second"


def test_an_os_error_is_one_line_and_exit_2(raising, capsys):
    raising(FileNotFoundError(2, "No such file or directory", "nope.csv"))
    code, _, err = run_main(capsys, "boom")
    line = one_error_line(code, err, EXIT_BAD_INPUT)
    assert "nope.csv" in line and "No such file" in line


def test_a_usage_error_is_one_line_and_exit_2(capsys):
    code, _, err = run_main(capsys, "nosuchverb")
    assert "nosuchverb" in one_error_line(code, err, EXIT_BAD_INPUT)
    code, _, err = run_main(capsys, "track")
    assert "--trajectory" in one_error_line(code, err, EXIT_BAD_INPUT)


@pytest.mark.parametrize("exc", [RuntimeError("kernel state corrupt"),
                                 ValueError("operands could not be broadcast"),
                                 ImportError("cannot import name 'x'")],
                         ids=["RuntimeError", "ValueError", "ImportError"])
def test_anything_else_is_a_bug_with_traceback_and_report_line(exc, raising, capsys):
    raising(exc)
    code, _, err = run_main(capsys, "boom")
    assert code == EXIT_BUG
    lines = err.strip("\n").splitlines()
    assert lines[0] == "Traceback (most recent call last):"
    assert f"{type(exc).__name__}: {exc}" in lines
    assert lines[-1] == BUG_REPORT
    assert "report" in BUG_REPORT and "traceback" in BUG_REPORT


def test_a_field_in_the_message_becomes_its_flag(raising, capsys):
    raising(ConfigError("SimConfig.physics_hz: must be a multiple of the rate loop's 500 Hz, "
                        "got 7"))
    code, _, err = run_main(capsys, "boom")
    assert one_error_line(code, err, EXIT_BAD_INPUT) == (
        "agiletrack: error: --physics-hz (SimConfig.physics_hz): must be a multiple of the "
        "rate loop's 500 Hz, got 7")


# ------------------------------------------------------------ field -> flag
def test_user_message_names_the_flag_and_keeps_the_field():
    assert user_message(ConfigError("PPOTrainConfig.n_envs: must be an integer >= 1, got 0")) \
        == "--n-envs (PPOTrainConfig.n_envs): must be an integer >= 1, got 0"
    # a field that is the flag in words is not repeated
    assert user_message(ConfigError("meeting point: [5.0, 2.0, 1.0] lies outside the box")) \
        == "--meeting-point: [5.0, 2.0, 1.0] lies outside the box"


@pytest.mark.parametrize("text", [
    "t.json: knots: decreasing at index 7",           # a file's message: source first
    "PPOTrainConfig.n_minibatches: must divide 448",  # a field no flag sets
    "SimConfig.physics_hz must be positive",          # no "field: " in front
])
def test_user_message_leaves_other_messages_alone(text):
    assert user_message(ConfigError(text)) == text


def _swarm_scenario():
    from agiletrack.experiments.swarm import make_scenario
    return make_scenario(2)


def _raises(call):
    """What ``call`` raises: the field in front of its message."""
    with pytest.raises(AgiletrackError) as e:
        call()
    return str(e.value).partition(": ")[0]


def _resume_of_another_job():
    import tempfile

    from agiletrack.experiments.report import run_comparison
    store = Path(tempfile.mkdtemp()) / "shards"
    run_comparison(["pid"], n=1, store=store)
    run_comparison(["pid"], n=2, store=store, resume=True)


def _cases():
    """(field, a library call that fails on it) for every entry of FIELD_FLAGS."""
    from agiletrack.core.response import step_response
    from agiletrack.core.sim import SimConfig
    from agiletrack.experiments.avoid import AvoidConfig, run_trials
    from agiletrack.experiments.cluster import ClusterConfig
    from agiletrack.experiments.report import run_comparison
    from agiletrack.experiments.swarm import make_scenario, schedule
    from agiletrack.learning.train import PPOTrainConfig, RunControl
    from agiletrack.reference.feasibility import scale_to_margin
    from agiletrack.reference.files import trajectory_text
    from agiletrack.reference.suites import thesis_trajectory
    return {
        "SimConfig.physics_hz": lambda: SimConfig(physics_hz=7),
        "SimConfig.control_hz": lambda: SimConfig(control_hz=7),
        "CrazyflieParams.mass_kg": lambda: plant_config(0.0, 1.0),
        "CrazyflieParams.effective_area_m2": lambda: plant_config(1.0, -1.0),
        "CrazyflieParams.max_thrust_n": lambda: plant_config(100.0, 1.0),
        "run_comparison.n": lambda: run_comparison(["pid"], n=0),
        "run_comparison.controllers": lambda: run_comparison([], n=1),
        "run_comparison.figure_run": lambda: run_comparison(["pid"], n=2, figure_run=2),
        "number of vehicles": lambda: make_scenario(0),
        "meeting point": lambda: make_scenario(2, (5.0, 2.0, 1.0)),
        "min_gap_s": lambda: schedule(_swarm_scenario().trajectories, (2.0, 2.0, 1.0), -1.0),
        "AvoidConfig.density_per_m2": lambda: AvoidConfig(density_per_m2=-1.0),
        "run_trials.trials": lambda: run_trials(None, 0),
        "ClusterConfig.address": lambda: ClusterConfig(backend="ray", address="head:port"),
        "ClusterConfig.shard_runs": lambda: ClusterConfig(shard_runs=0),
        "resume": _resume_of_another_job,
        "PPOTrainConfig.total_steps": lambda: PPOTrainConfig(total_steps=0),
        "PPOTrainConfig.n_envs": lambda: PPOTrainConfig(n_envs=0),
        "PPOTrainConfig.eval_every_steps": lambda: PPOTrainConfig(eval_every_steps=0),
        "PPOTrainConfig.pool_size": lambda: PPOTrainConfig(pool_size=0),
        "PPOTrainConfig.n_validation": lambda: PPOTrainConfig(n_validation=0),
        "PPOTrainConfig.wall_fraction": lambda: PPOTrainConfig(wall_fraction=2.0),
        "PPOTrainConfig.wall_penalty": lambda: PPOTrainConfig(wall_penalty=float("inf")),
        "PPOTrainConfig.nominal_steps": lambda: PPOTrainConfig(nominal_steps=-1),
        "PPOTrainConfig.seed": lambda: PPOTrainConfig(seed=2 ** 32),
        "RunControl.checkpoint_every_s": lambda: RunControl(checkpoint_every_s=float("nan")),
        "time-scale factor": lambda: thesis_trajectory(0).time_scaled(float("inf")),
        "dt": lambda: trajectory_text(thesis_trajectory(0), "waypoints", dt_s=float("nan")),
        "margin": lambda: scale_to_margin(thesis_trajectory(0), float("nan")),
        "amplitude": lambda: step_response("thesis", "roll", 0.0),
        "duration_s": lambda: step_response("thesis", "roll", 5.0, duration_s=0.0),
        "firmware": lambda: PPOTrainConfig(vehicle="cf21-brushless", firmware="thesis"),
    }


def test_every_table_entry_is_tested():
    assert set(_cases()) == set(FIELD_FLAGS)


@pytest.mark.parametrize("field", sorted(FIELD_FLAGS))
def test_the_library_names_each_tabled_field(field):
    assert _raises(_cases()[field]) == field


def _option_flags(command) -> set[str]:
    flags = set()
    for p in command.params:
        flags.update(p.opts)
    for sub in getattr(command, "commands", {}).values():
        flags |= _option_flags(sub)
    return flags


def test_every_tabled_flag_is_an_option():
    assert set(FIELD_FLAGS.values()) <= _option_flags(cli)


# ---------------------------------------------------------- library defaults
def _library_options(command, path=()):
    for p in command.params:
        if isinstance(p, LibraryOption):
            yield " ".join(path), p
    for name, sub in getattr(command, "commands", {}).items():
        yield from _library_options(sub, (*path, name))


@pytest.mark.parametrize("verb, option", list(_library_options(cli)),
                         ids=lambda x: x if isinstance(x, str) else x.opts[0])
def test_every_library_default_exists(verb, option):
    # a renamed field or parameter fails here, not in a user's --help
    defaults = [d for d in (option.default, option.help_default) if isinstance(d, LibraryDefault)]
    assert defaults, f"{verb} {option.opts[0]}: no library default"
    for d in defaults:
        assert d() is not None


def test_defaults_are_the_library_s():
    from agiletrack.core.sim import SimConfig
    from agiletrack.hardware.fly import FlightOptions, SafetyEnvelope
    ctx = click.Context(cli)
    track = cli.commands["track"]
    fly = cli.commands["fly"]

    def default(command, name):
        return next(p for p in command.params if p.name == name).get_default(ctx)
    # --physics-hz unset: the simulator takes the preset's main-loop rate itself
    assert default(track, "physics_hz") is None
    assert SimConfig(physics_hz=default(track, "physics_hz")).physics_hz == SimConfig().physics_hz
    assert default(track, "control_hz") == SimConfig().control_hz
    assert default(fly, "max_tilt_deg") == SafetyEnvelope().max_tilt_deg
    assert default(fly, "hold_s") == FlightOptions().hold_s
    assert default(fly, "geofence") == "0,0,0,4,4,2"
