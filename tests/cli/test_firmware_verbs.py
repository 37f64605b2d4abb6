"""The firmware presets on the command line: ``--firmware`` on the simulating verbs
(default ``thesis``, recorded in their JSON), ``--physics-hz`` against the preset's
main loop, ``agiletrack firmware show`` and ``agiletrack firmware step``.

The flag and error checks run in process (``agiletrack.cli.main``); the ones that
fly run the command line in a subprocess, small (one step response, ``compare --n
2``); swarm, avoid and training are ``slow``."""

from __future__ import annotations

import dataclasses
import json

import click
import pytest
from helpers import run_cli

from agiletrack.cli import cli, main
from agiletrack.core.presets import PRESET_NAMES, PRESETS, describe_preset

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SIMULATING = (("track",), ("compare",), ("swarm",), ("avoid",))
STEP_KEYS = {"firmware", "vehicle", "tag", "axis", "amplitude", "unit", "duration_s", "t63_s",
             "t90_s", "peak", "overshoot_pct", "value_at_end", "figure"}


def command(*path):
    c = cli
    for name in path:
        c = c.commands[name]
    return c


def param(cmd, name):
    return next(p for p in cmd.params if p.name == name)


def run_main(capsys, *argv) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return e.value.code, out, err


def error_line(code, out, err) -> str:
    """The one ``agiletrack: error:`` line of a bad-input exit (2), nothing on stdout."""
    assert code == 2, err
    assert out == "" and "Traceback" not in err
    lines = err.strip("\n").splitlines()
    assert len(lines) == 1 and lines[0].startswith("agiletrack: error: "), err
    return lines[0]


def one_json(stdout: str):
    assert stdout.strip(), "expected a JSON document on stdout"
    return json.loads(stdout)


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    """The test's own folder as the working directory (where default --out goes)."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


# ------------------------------------------------------------------- the flag
@pytest.mark.parametrize("path", SIMULATING, ids=" ".join)
def test_firmware_flag_defaults_to_the_vehicle_s_own(path):
    from agiletrack.core.params import CRAZYFLIE, CRAZYFLIE_BRUSHLESS
    from agiletrack.core.presets import CURRENT_CF21BL, THESIS
    from agiletrack.core.sim import SimConfig
    cmd = command(*path)
    p = param(cmd, "firmware")
    assert p.get_default(click.Context(cmd)) is None  # unset: the vehicle's default
    assert tuple(p.type.choices) == PRESET_NAMES
    assert "(default thesis; current for cf21-brushless)" in " ".join(
        cmd.get_help(click.Context(cmd, info_name=path[-1])).split())
    assert SimConfig(params=CRAZYFLIE).firmware is THESIS
    assert SimConfig(params=CRAZYFLIE_BRUSHLESS).firmware is CURRENT_CF21BL


def test_train_firmware_flag_leaves_the_default_to_the_training_config():
    from agiletrack.learning.train import PPOTrainConfig
    cmd = command("train", "ppo")
    p = param(cmd, "firmware")
    assert p.get_default(click.Context(cmd)) is None  # unset: the config's own default
    assert tuple(p.type.choices) == PRESET_NAMES
    assert PPOTrainConfig().firmware == "thesis"
    assert "(default thesis; current for cf21-brushless)" in " ".join(
        cmd.get_help(click.Context(cmd)).split())
    assert PPOTrainConfig(vehicle="cf21-brushless").firmware == "current"


@pytest.mark.parametrize("path", [*SIMULATING, ("train", "ppo"), ("firmware", "show"),
                                  ("firmware", "step")], ids=" ".join)
def test_help_lists_the_presets(path):
    cmd = command(*path)
    text = cmd.get_help(click.Context(cmd, info_name=path[-1]))
    assert "--firmware" in text and "thesis|legacy-2015|current" in text


@pytest.mark.parametrize("argv", [
    ["track", "--trajectory", "t.json", "--out", "o"], ["compare", "--n", 1, "--out", "o"],
    ["swarm", "--out", "o"], ["avoid", "--out", "o"], ["train", "ppo", "--out", "o"],
    ["firmware", "show"], ["firmware", "step", "--axis", "roll", "--amplitude", 5, "--out", "o"],
], ids=lambda a: " ".join(map(str, a[:2])))
def test_an_unknown_preset_is_one_line_before_any_work(argv, in_tmp, capsys):
    code, out, err = run_main(capsys, *argv, "--firmware", "px4")
    line = error_line(code, out, err)
    assert "--firmware" in line and "'px4'" in line
    assert all(name in line for name in PRESET_NAMES)
    assert list(in_tmp.iterdir()) == []


@pytest.mark.parametrize("firmware, physics_hz, loop_hz", [
    ("current", 500, 1000), ("current", 1500, 1000), ("thesis", 750, 500),
    ("legacy-2015", 250, 500)])
def test_physics_hz_must_be_a_multiple_of_the_preset_s_main_loop(firmware, physics_hz, loop_hz,
                                                                  in_tmp, capsys):
    from agiletrack.reference.trajectory import thesis_trajectory
    thesis_trajectory(7).save(in_tmp / "t.json")
    code, out, err = run_main(capsys, "track", "--trajectory", "t.json", "--firmware", firmware,
                              "--physics-hz", physics_hz, "--out", "o")
    line = error_line(code, out, err)
    assert line.startswith("agiletrack: error: --physics-hz (SimConfig.physics_hz): ")
    assert f"{loop_hz} Hz ({firmware} firmware)" in line and f"got {physics_hz}" in line
    assert sorted(p.name for p in in_tmp.iterdir()) == ["t.json"]


def test_a_resumed_training_keeps_its_firmware(in_tmp, capsys):
    code, out, err = run_main(capsys, "train", "ppo", "--resume", "--firmware", "current",
                              "--out", "o")
    assert "--resume" in error_line(code, out, err)
    assert list(in_tmp.iterdir()) == []


# ---------------------------------------------------------------- firmware show
@pytest.mark.parametrize("name", PRESET_NAMES)
def test_show_json_lists_every_constant_with_unit_and_source(name, capsys):
    code, out, _ = run_main(capsys, "firmware", "show", "--firmware", name, "--json")
    assert code == 0
    doc = one_json(out)
    preset = PRESETS[name]
    assert doc["firmware"] == name and doc["tag"] == preset.tag
    assert doc["vehicle"] == "cf21"
    fields = [f.name for f in dataclasses.fields(preset)
              if f.name not in ("name", "tag", "vehicle", "sources")]
    assert list(doc["constants"]) == fields
    for field, value, unit, source in describe_preset(preset):
        c = doc["constants"][field]
        assert c["source"] == source and source.strip()
        assert c["unit"] == unit
        shown = value.value if hasattr(value, "value") else value
        assert c["value"] == (list(shown) if isinstance(shown, tuple) else shown)


def test_show_sources_cite_the_firmware_tag(capsys):
    code, out, _ = run_main(capsys, "firmware", "show", "--firmware", "current", "--json")
    assert code == 0
    sources = [c["source"] for c in one_json(out)["constants"].values()]
    # the current preset's constants come from tag 2026.08 (file:line), or are unused
    cited = [s for s in sources if s.startswith("2026.08 ")]
    assert len(cited) > len(sources) // 2
    assert any("platform_defaults_cf2.h:" in s for s in cited)


def test_show_table_names_every_constant(capsys):
    code, out, _ = run_main(capsys, "firmware", "show", "--firmware", "legacy-2015")
    assert code == 0
    assert "legacy-2015" in out and PRESETS["legacy-2015"].tag in out
    for field, _, _, _ in describe_preset(PRESETS["legacy-2015"]):
        assert field in out
    assert "[Hz]" in out  # units shown as written, not taken for markup


# ---------------------------------------------------------------- firmware step
@pytest.mark.parametrize("args, words", [
    (["--axis", "spin", "--amplitude", 5], ["--axis", "'spin'", "yawrate"]),
    (["--axis", "roll", "--amplitude", 0], ["--amplitude", "nonzero", "got 0.0"]),
    (["--axis", "roll", "--amplitude", 46], ["--amplitude", "45 deg", "got 46.0"]),
    (["--axis", "pitch", "--amplitude", -50], ["--amplitude", "45 deg", "got -50.0"]),
    (["--axis", "yawrate", "--amplitude", 721], ["--amplitude", "720 deg/s", "got 721.0"]),
    (["--axis", "roll", "--amplitude", "nan"], ["--amplitude", "got nan"]),
    (["--axis", "roll", "--amplitude", 5, "--duration", 0], ["--duration", "got 0.0"]),
    (["--axis", "roll", "--amplitude", 5, "--duration", 31], ["--duration", "30", "got 31.0"]),
    (["--axis", "roll"], ["--amplitude"]),
    (["--amplitude", 5], ["--axis"]),
], ids=["axis", "zero", "roll-range", "pitch-range", "yawrate-range", "nan", "duration-0",
        "duration-31", "no-amplitude", "no-axis"])
def test_step_bad_input_is_one_line_before_any_work(args, words, in_tmp, capsys):
    code, out, err = run_main(capsys, "firmware", "step", *args, "--out", "o")
    line = error_line(code, out, err)
    for w in words:
        assert w in line, (w, line)
    assert list(in_tmp.iterdir()) == []


def test_step_json_is_the_library_s_response(tmp_path):
    from agiletrack.core.response import step_response
    p = run_cli("firmware", "step", "--firmware", "current", "--axis", "pitch", "--amplitude",
                -8, "--duration", 1.5, "--no-figure", "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    doc = one_json(p.stdout)
    assert set(doc) == STEP_KEYS
    assert (doc["firmware"], doc["axis"], doc["amplitude"], doc["unit"], doc["duration_s"]) == \
        ("current", "pitch", -8.0, "deg", 1.5)
    assert doc["tag"] == PRESETS["current"].tag
    assert doc["figure"] is None and list(tmp_path.iterdir()) == []  # --no-figure: no files
    expected = step_response("current", "pitch", -8.0, duration_s=1.5).metrics()
    assert {k: doc[k] for k in expected} == pytest.approx(expected)
    assert 0 < doc["t63_s"] < doc["t90_s"] < 1.5


def test_step_writes_the_comparison_figure_and_a_table(tmp_path):
    p = run_cli("firmware", "step", "--firmware", "legacy-2015", "--axis", "yawrate",
                "--amplitude", 60, "--out", "figs", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    png = tmp_path / "figs" / "step-yawrate-legacy-2015.png"
    assert png.read_bytes()[:8] == PNG_MAGIC
    assert sorted(str(f.relative_to(tmp_path)) for f in tmp_path.rglob("*")) == \
        ["figs", "figs/step-yawrate-legacy-2015.png"]  # no temporary file left
    for words in ("t63", "t90", "peak", "overshoot", "value at the end", "deg/s",
                  f"wrote {png.relative_to(tmp_path)}"):
        assert words in p.stdout


# ---------------------------------------------------------- simulating verbs
def test_compare_records_and_flies_the_preset(tmp_path):
    from agiletrack.core.sim import SimConfig
    from agiletrack.experiments.report import run_comparison
    p = run_cli("compare", "--n", 2, "--controllers", "pid", "--firmware", "legacy-2015",
                "--out", "rep", "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    doc = one_json(p.stdout)
    assert doc["firmware"] == "legacy-2015"
    rep = tmp_path / "rep"
    assert json.loads((rep / "metrics.json").read_text())["firmware"] == "legacy-2015"
    assert "Firmware preset: `legacy-2015` (2015.08.1" in (rep / "summary.md").read_text()
    # the vehicles flew the preset: the library's numbers for it, not the thesis model's
    legacy = run_comparison(["pid"], n=2, config=SimConfig(firmware="legacy-2015"))
    thesis = run_comparison(["pid"], n=2)
    assert doc["controllers"]["pid"]["rms"] == legacy["controllers"]["pid"]["rms"]
    assert doc["controllers"]["pid"]["rms"] != thesis["controllers"]["pid"]["rms"]
    assert thesis["firmware"] == "thesis"


def test_track_records_the_preset(tmp_path):
    from agiletrack.reference.trajectory import thesis_trajectory
    thesis_trajectory(7).save(tmp_path / "t.json")
    p = run_cli("track", "--trajectory", "t.json", "--firmware", "current", "--no-figure",
                "--out", "o", "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    doc = one_json(p.stdout)
    assert doc["firmware"] == "current"
    assert json.loads((tmp_path / "o" / "metrics.json").read_text()) == doc


@pytest.mark.slow
def test_swarm_records_the_preset(tmp_path):
    p = run_cli("swarm", "--n", 2, "--firmware", "current", "--out", "s", "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert one_json(p.stdout)["firmware"] == "current"
    assert json.loads((tmp_path / "s" / "report.json").read_text())["firmware"] == "current"


@pytest.mark.slow
def test_avoid_records_the_preset(tmp_path):
    p = run_cli("avoid", "--trials", 2, "--show", 1, "--firmware", "legacy-2015", "--out", "a",
                "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert one_json(p.stdout)["firmware"] == "legacy-2015"
    report = json.loads((tmp_path / "a" / "report.json").read_text())
    assert report["firmware"] == "legacy-2015"
    assert [r["seed"] for r in report["runs"]] == [0, 1]
    assert not any("recording" in r for r in report["runs"])  # figures only, not JSON
    for name in ("avoid.png", "avoid_trials.png"):  # the chosen trial, and every trial
        assert (tmp_path / "a" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    p = run_cli("avoid", "--trials", 2, "--show", 5, "--out", "b", cwd=tmp_path)
    assert p.returncode == 2 and "--show" in p.stderr and "0..1" in p.stderr
    assert not (tmp_path / "b").exists()


@pytest.mark.slow
def test_train_records_the_preset_in_the_policy_manifest(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("stable_baselines3")
    from agiletrack.control.ppo import MLPPolicy
    p = run_cli("train", "ppo", "--firmware", "legacy-2015", "--steps", 1024, "--n-envs", 8,
                "--pool-size", 4, "--eval-every", 512, "--n-validation", 2, "--out", "t",
                "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert one_json(p.stdout)["config"]["firmware"] == "legacy-2015"
    for name in ("policy.npz", "best_policy.npz"):
        manifest = MLPPolicy.load(tmp_path / "t" / name).manifest
        assert manifest["firmware"] == "legacy-2015"
        assert manifest["training"]["firmware"] == "legacy-2015"
