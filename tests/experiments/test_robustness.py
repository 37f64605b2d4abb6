"""The robustness benchmark: the set end to end on tiny trajectories, the batching
(each block as if flown alone), the first magnitude leaving the box, bad input."""

import json

import numpy as np
import pytest
from helpers import cli_error_line, run_cli
from markdown_tables import rendered_tables

from agiletrack.control import make_controller
from agiletrack.core.errors import ConfigError
from agiletrack.core.plant import NOMINAL, REALISTIC
from agiletrack.core.sim import SimConfig
from agiletrack.experiments import robustness as R
from agiletrack.experiments.runner import run_batch
from agiletrack.reference.suites import DEGREE
from agiletrack.reference.trajectory import Trajectory


def _dash(start_m, end_m, duration_s: float) -> Trajectory:
    """A short move from rest to rest: clamped B-spline, control points on a line."""
    n_cp = DEGREE + 3
    s = np.r_[0.0, 0.0, 0.0, np.linspace(0.0, 1.0, n_cp - 6), 1.0, 1.0, 1.0]
    cp = np.asarray(start_m) + s[:, None] * (np.asarray(end_m) - np.asarray(start_m))
    inner = np.linspace(0.0, duration_s, n_cp - DEGREE + 1)
    knots = np.r_[np.zeros(DEGREE), inner, np.full(DEGREE, duration_s)]
    return Trajectory(knots, cp)


TINY = [_dash((1.0, 1.0, 1.0), (1.3, 1.2, 1.1), 1.0),
        _dash((2.0, 2.5, 1.2), (1.7, 2.6, 1.0), 1.2)]
SWEEPS = [R.Perturbation("latency", "declared latency", "ms", (0.0, 20.0),
                         lambda m: {"latency_s": m / 1000.0}),
          R.Perturbation("attitude_noise", "attitude noise", "deg", (0.0, 0.5),
                         lambda m: {"attitude_noise_deg": m}),
          R.Perturbation("motor_lag", "motor lag", "x", (1.0, 2.0),
                         lambda m: {"motor_lag_scale": m})]


@pytest.fixture(scope="module")
def result():
    calls = []
    res = R.run_robustness(["lqi"], n_runs=2, seed=3, perturbations=SWEEPS,
                           trajectories=TINY, progress=lambda *a: calls.append(a))
    return res, calls


def test_every_cell_is_its_plant_flown_alone(result):
    res, calls = result
    cells = res.cells["lqi"]
    assert set(cells) == {"latency", "attitude_noise", "motor_lag"}
    for p in SWEEPS:
        assert [c["magnitude"] for c in cells[p.name]] == list(p.magnitudes)
        assert cells[p.name][0] == {"magnitude": p.magnitudes[0], **res.nominal["lqi"]}
    # each block, concatenated with others and split by duration, gives what its plant
    # gives alone (the latency block declared to the tracker through SimConfig.plant)
    alone = {"nominal": NOMINAL, "latency": SWEEPS[0].model(20.0),
             "attitude_noise": SWEEPS[1].model(0.5), "motor_lag": SWEEPS[2].model(2.0)}
    for key, model in alone.items():
        r = run_batch(make_controller("lqi"), TINY, SimConfig(plant=model), seed=3,
                      plant_draw=model.draw(2, 3)).summary()
        got = res.nominal["lqi"] if key == "nominal" else cells[key][1]
        assert got["pos_cm"] == pytest.approx(r["rms"]["pos_cm"], rel=1e-9)
        assert got["x_cm"] == pytest.approx(r["rms"]["x_cm"], rel=1e-9)
        assert got["crashed"] == r["crashed"] and got["out_of_bounds"] == r["out_of_bounds"]
    r = run_batch(make_controller("lqi"), TINY, SimConfig(plant=REALISTIC), seed=3).summary()
    assert res.realistic["lqi"]["pos_cm"] == pytest.approx(r["rms"]["pos_cm"], rel=1e-9)
    # the perturbations change the flight (the sweep is not the nominal block again)
    assert cells["latency"][1]["pos_cm"] != cells["latency"][0]["pos_cm"]
    assert cells["motor_lag"][1]["pos_cm"] != cells["motor_lag"][0]["pos_cm"]
    # progress: one tracker, rising to its total
    # runs over every block: the nominal plant and each perturbation's other magnitude
    # (3), and the realistic domain, 2 runs each
    done = [c[0] for c in calls]
    assert done == sorted(done) and done[-1] == calls[-1][1] == 2 * 5


def test_report_folder_and_document(result, tmp_path):
    res, _ = result
    R.write_report(res, tmp_path)
    assert {p.name for p in tmp_path.iterdir()} == {"summary.md", "robustness.json",
                                                    "robustness.png"}
    doc = json.loads((tmp_path / "robustness.json").read_text())
    assert doc == json.loads(json.dumps(res.as_dict()))
    lqi = doc["results"]["lqi"]
    assert lqi["perturbations"]["motor_lag"]["cells"][1]["magnitude"] == 2.0
    assert lqi["perturbations"]["latency"]["first_leaving"] == res.first_leaving("lqi",
                                                                                 "latency")
    assert (tmp_path / "robustness.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (tmp_path / "summary.md").read_text()
    assert "## Realistic domain" in md and "## motor_lag" in md
    tables = rendered_tables(md)
    assert all(len(row) == len(t[0]) for t in tables for row in t)
    assert tables[0][1][0] == "nominal"
    assert tables[0][1][res.trackers.index("lqi") + 1] == f"{res.nominal['lqi']['pos_cm']:.3g}"


def test_first_leaving_is_the_first_magnitude_with_a_failed_run():
    assert R.first_leaving([0, 10, 20, 40], [0, 0, 0, 0]) is None
    assert R.first_leaving([0, 10, 20, 40], [0, 0, 3, 0]) == 20
    assert R.first_leaving([0, 10, 20, 40], [0, 1, 5, 9]) == 10
    assert R.first_leaving([1.0, 2.0], [2, 0]) == 1.0  # failing on the nominal plant
    with pytest.raises(ValueError, match="zip"):  # lengths differ
        R.first_leaving([0, 1], [0])
    cells = {"t": {"p": [{"magnitude": m, "crashed": c, "out_of_bounds": o}
                         for m, c, o in ((0.0, 0, 0), (0.5, 0, 2), (1.0, 1, 0))]}}
    res = R.RobustnessResult(trackers=["t"], perturbations=[], n_runs=1, seed=0,
                             firmware="thesis", vehicle="cf21", cells=cells, nominal={},
                             realistic={}, wall_s={})
    assert res.first_leaving("t", "p") == 0.5


def test_standard_set_starts_nominal_and_grows():
    assert len(R.STANDARD_SET) >= 8 and len(R.PERTURBATION_NAMES) == len(R.STANDARD_SET)
    for p in R.STANDARD_SET:
        assert p.model(p.magnitudes[0]) == NOMINAL
        assert list(p.magnitudes) == sorted(p.magnitudes) and len(p.magnitudes) >= 4
        for m in p.magnitudes[1:]:
            model = p.model(m)
            assert model != NOMINAL and not model.nominal
            model.check_ticks(500)
            model.check_ticks(1000)
    lat = R.PERTURBATIONS["latency"]
    assert lat.model(20.0).expected_latency_s == pytest.approx(0.020)


@pytest.mark.parametrize("kwargs, field", [
    ({"n_runs": 0}, "run_robustness.n_runs"),
    ({"n_runs": 2.5}, "run_robustness.n_runs"),
    ({"seed": -1}, "run_robustness.seed"),
    ({"perturbations": ["latency", "nope"]}, "run_robustness.perturbations"),
    ({"perturbations": ["latency", "latency"]}, "run_robustness.perturbations"),
    ({"perturbations": []}, "run_robustness.perturbations"),
    ({"trackers": []}, "run_robustness.trackers"),
    ({"trackers": ["lqi", "nope"]}, "unknown controller"),
    ({"trajectories": TINY[:1]}, "run_robustness.trajectories"),
])
def test_bad_input_is_refused_before_any_flight(kwargs, field):
    calls = []
    args = {"trackers": ["lqi"], "n_runs": 2, "trajectories": TINY,
            "progress": lambda *a: calls.append(a)} | kwargs
    with pytest.raises(ConfigError, match=field):
        R.run_robustness(**args)
    assert calls == []


@pytest.mark.parametrize("args, flag", [
    (["--perturbations", "latency,nope"], "--perturbations"),
    (["--perturbations", ","], "--perturbations"),
    (["--n", "0"], "--n"),
    (["--seed", "-1"], "--seed"),
    (["--controllers", "nope"], "--controllers"),
    (["--firmware", "nope"], "--firmware"),
])
def test_cli_bad_flags_are_one_line_and_exit_2(args, flag, tmp_path):
    r = run_cli("robustness", *args, "--out", tmp_path / "rep")
    line = cli_error_line(r, code=2)
    assert line.startswith("agiletrack: error:") and flag in line
    assert not (tmp_path / "rep").exists()


def test_cli_help_names_the_set():
    r = run_cli("robustness", "--help")
    assert r.returncode == 0
    text = "".join(r.stdout.split())  # the help wraps the list anywhere
    assert ",".join(R.PERTURBATION_NAMES) in text
    assert ",".join(R.DEFAULT_TRACKERS) in text
    for flag in ("--perturbations", "--no-figure", "--json", "--firmware"):
        assert flag in r.stdout
