"""``--vehicle`` on the command line: every verb that flies, checks or lists a vehicle takes
it; the brushless flies its own firmware build and its own model, a preset it has no build
of is one line naming ``--firmware``; ``limits`` lists its limits and its parameters."""

from __future__ import annotations

import json

import click
import pytest
from helpers import cli_error_line, run_cli

from agiletrack.cli import cli
from agiletrack.core.params import CRAZYFLIE_BRUSHLESS, VEHICLE_NAMES, describe

VEHICLE_VERBS = (("track",), ("compare",), ("robustness",), ("swarm",), ("avoid",), ("fly",),
                 ("sitl",), ("train", "ppo"), ("firmware", "show"), ("firmware", "step"),
                 ("limits",), ("trajectory", "check"), ("trajectory", "scale"),
                 ("trajectory", "show"), ("trajectory", "random"), ("trajectory", "shape"))


def command(*path):
    c = cli
    for name in path:
        c = c.commands[name]
    return c


@pytest.mark.parametrize("path", VEHICLE_VERBS, ids=" ".join)
def test_every_vehicle_verb_takes_the_flag(path):
    cmd = command(*path)
    p = next(p for p in cmd.params if p.name == "vehicle")
    assert tuple(p.type.choices) == VEHICLE_NAMES
    default = p.get_default(click.Context(cmd))
    assert default == (None if path == ("train", "ppo") else "cf21")
    assert "cf21-brushless" in cmd.get_help(click.Context(cmd, info_name=path[-1]))


def test_limits_lists_the_brushless_limits_and_parameters():
    r = run_cli("limits", "--vehicle", "cf21-brushless", "--params", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    p = CRAZYFLIE_BRUSHLESS
    assert doc["vehicle"] == "cf21-brushless"
    assert doc["hover_rpm"] == p.hover_rpm and doc["max_thrust_n"] == p.max_thrust_n
    assert doc["mass_kg"] == 0.0393 and doc["thrust_to_weight"] == p.max_thrust_n / p.weight_n
    assert doc["a_max_at_rest_m_s2"] == p.a_max_m_s2(0.0)
    assert "max_climb_rate_thesis_printed_m_s" not in doc  # the thesis's figure is the cf21's
    for name, value, unit, source in describe(p):
        row = doc["params"][name]
        assert row["unit"] == unit and row["source"] == source and source
        assert row["value"] == getattr(value, "value", value)
    table = run_cli("limits", "--vehicle", "cf21-brushless")
    assert "Crazyflie 2.1 Brushless derived limits" in table.stdout


@pytest.mark.parametrize("args", [
    ("track", "--trajectory", "t.json", "--firmware", "thesis"),
    ("compare", "--n", "1", "--firmware", "legacy-2015"),
    ("robustness", "--n", "1", "--firmware", "thesis"),
    ("firmware", "show", "--firmware", "thesis"),
    ("train", "ppo", "--out", "run", "--firmware", "thesis"),
], ids=lambda a: a[0])
def test_a_preset_the_vehicle_has_no_build_of_is_one_line(args, tmp_path):
    r = run_cli(*args, "--vehicle", "cf21-brushless", cwd=tmp_path)
    line = cli_error_line(r, code=2)
    assert "--firmware" in line and "cf21-brushless has no" in line, line
    assert list(tmp_path.iterdir()) == []  # nothing flown, nothing written


def test_track_on_the_brushless_is_the_library_flight(tmp_path):
    from agiletrack.control import make_controller
    from agiletrack.core.sim import SimConfig
    from agiletrack.experiments.runner import run_batch
    from agiletrack.reference.suites import thesis_trajectory
    traj = thesis_trajectory(3)
    traj.save(tmp_path / "t.json")
    r = run_cli("track", "--trajectory", "t.json", "--controller", "lqr", "--vehicle",
                "cf21-brushless", "--no-figure", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["vehicle"] == "cf21-brushless" and doc["firmware"] == "current"
    B = CRAZYFLIE_BRUSHLESS
    want = run_batch(make_controller("lqr", model_params=B), [traj],
                     SimConfig(params=B)).run_metrics(0)
    assert doc["rms"] == want["rms"] and doc["max_pos_error_cm"] == want["max_pos_error_cm"]
    cf21 = run_batch(make_controller("lqr"), [traj], SimConfig(firmware="current")).run_metrics(0)
    assert doc["rms"] != cf21["rms"]  # another vehicle, another flight
    r = run_cli("firmware", "show", "--vehicle", "cf21-brushless", "--json")
    shown = json.loads(r.stdout)
    assert shown["firmware"] == "current" and "cf21bl" in shown["tag"]
    assert shown["constants"]["rate_kp_pwm_per_deg_s"]["value"] == 200.0


def test_firmware_step_on_the_brushless_draws_it_against_the_cf21(tmp_path):
    r = run_cli("firmware", "step", "--vehicle", "cf21-brushless", "--axis", "roll",
                "--amplitude", 5, "--duration", 0.5, "--out", tmp_path / "fs", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["vehicle"] == "cf21-brushless" and doc["firmware"] == "current"
    png = tmp_path / "fs" / "step-roll-current-cf21-brushless.png"
    assert doc["figure"] == str(png) and png.read_bytes()[:4] == b"\x89PNG"
