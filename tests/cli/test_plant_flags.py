"""``--plant FILE`` and ``--domain NAME|FILE`` on track, compare, swarm, avoid, train
ppo and sitl: bad files are one line before any flight, the nominal plant changes no
result, an off-nominal plant is flown, recorded and reproduced from its record, and
the sitl streams the plant's sensing."""

from __future__ import annotations

import json
import socket
import time

import pytest
from helpers import cli_error_line, free_port, run_cli

from agiletrack.core.plant import NOMINAL, REALISTIC, PlantModel, plant_from_data, uniform

VERBS = {  # verb -> the arguments it needs besides the plant (tiny runs)
    "track": ["--trajectory", "t.json", "--no-figure", "--out", "o"],
    "compare": ["--controllers", "lqi", "--n", "2", "--out", "o"],
    "swarm": ["--n", "2", "--out", "o"],
    "avoid": ["--trials", "1", "--out", "o"],
    "train ppo": ["--out", "o"],
    "sitl": ["--duration-s", "0"],
}

BAD_PLANTS = [  # (file name, content, words the one line must hold)
    ("key.toml", "latency_s = 0.002\nwnd_x_m_s = 1.0\n", ["key.toml", "wnd_x_m_s", "unknown key"]),
    ("neg.toml", "attitude_noise_deg = -0.1\n", ["neg.toml", "attitude_noise_deg", "-0.1"]),
    ("inv.json", '{"thrust_scale": {"uniform": [1.1, 0.9]}}',
     ["inv.json", "thrust_scale", "inverted"]),
    ("tick.toml", "latency_s = 0.0015\n", ["tick.toml", "latency_s", "0.0015", "physics ticks",
                                           "500 Hz"]),
    ("syntax.toml", "latency_s = = 1\n", ["syntax.toml", "TOML"]),
]


@pytest.fixture(scope="module")
def traj(tmp_path_factory):
    d = tmp_path_factory.mktemp("traj")
    r = run_cli("trajectory", "random", "--seed", "3", "--out", "t.json", cwd=d)
    assert r.returncode == 0, r.stderr
    return d / "t.json"


def _in(tmp_path, traj):
    (tmp_path / "t.json").write_bytes(traj.read_bytes())
    return tmp_path


def _error(tmp_path, verb, *args) -> str:
    r = run_cli(*verb.split(), *VERBS[verb], *args, cwd=tmp_path)
    line = cli_error_line(r, code=2)
    assert line.startswith("agiletrack: error: "), line
    assert not (tmp_path / "o").exists(), "an output was written before the error"
    return line


def _track(tmp_path, *args) -> dict:
    r = run_cli("track", *VERBS["track"], "--controller", "lqi", "--json", *args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _same_flight(a: dict, b: dict) -> bool:
    """Every figure of two track documents but the wall-clock timings and the plant."""
    def strip(d):
        return {k: v for k, v in d.items() if k not in ("control_ms", "plant")}
    return strip(a) == strip(b)


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("name, content, words", BAD_PLANTS, ids=[b[0] for b in BAD_PLANTS])
def test_a_bad_plant_file_is_one_line_naming_file_key_and_problem(name, content, words,
                                                                  tmp_path, traj):
    _in(tmp_path, traj)
    (tmp_path / name).write_text(content)
    line = _error(tmp_path, "track", "--plant", name)
    for w in words:
        assert w in line, line
    # the same file given as a domain says the same
    assert _error(tmp_path, "track", "--domain", name) == line


@pytest.mark.parametrize("verb", sorted(VERBS))
def test_every_verb_refuses_a_bad_plant_before_any_work(verb, tmp_path, traj):
    _in(tmp_path, traj)
    (tmp_path / "key.toml").write_text("wnd_x_m_s = 1.0\n")
    line = _error(tmp_path, verb, "--plant", "key.toml")
    assert "key.toml: wnd_x_m_s: unknown key" in line, line
    # a latency between ticks is refused at the verb's physics rate
    (tmp_path / "tick.toml").write_text("latency_s = 0.0015\n")
    assert "latency_s: 0.0015 s is not a whole number of physics ticks" in _error(
        tmp_path, verb, "--domain", "tick.toml")


def test_a_missing_plant_file_names_it(tmp_path, traj):
    _in(tmp_path, traj)
    line = _error(tmp_path, "track", "--plant", "nowhere.toml")
    assert "nowhere.toml" in line and "cannot read" in line, line


def test_plant_and_domain_are_alternatives(tmp_path, traj):
    _in(tmp_path, traj)
    (tmp_path / "lab.toml").write_text("latency_s = 0.006\n")
    line = _error(tmp_path, "track", "--plant", "lab.toml", "--domain", "realistic")
    assert "--plant" in line and "--domain" in line and "one of them" in line, line


def test_an_unknown_domain_lists_the_domains(tmp_path, traj):
    _in(tmp_path, traj)
    line = _error(tmp_path, "track", "--domain", "windy")
    assert "--domain" in line and "'windy'" in line and "nominal, realistic" in line, line


def test_a_domain_name_given_to_plant_points_to_domain(tmp_path, traj):
    _in(tmp_path, traj)
    line = _error(tmp_path, "track", "--plant", "realistic")
    assert "--plant" in line and "--domain realistic" in line, line


def test_a_resumed_training_keeps_its_plant(tmp_path):
    r = run_cli("train", "ppo", "--out", "o", "--resume", "--domain", "nominal", cwd=tmp_path)
    line = cli_error_line(r, code=2)
    assert "--resume" in line and "keeps its configuration" in line, line


def test_every_verb_has_both_flags():
    from agiletrack.cli import cli
    for verb in VERBS:
        command = cli
        for word in verb.split():
            command = command.commands[word]
        flags = {o for p in command.params for o in p.opts}
        assert {"--plant", "--domain"} <= flags, verb


# ------------------------------------------------------------- nominal plant
def test_nominal_track_is_the_library_flight_of_before(tmp_path, traj):
    """No flag, ``--domain nominal`` and a file of nominal values fly what the
    command flew before the flags (no seed, no plant), bit for bit."""
    from agiletrack.control import make_controller
    from agiletrack.core.sim import SimConfig
    from agiletrack.experiments.runner import run_batch
    from agiletrack.reference.trajectory import load_trajectory
    _in(tmp_path, traj)
    before = run_batch(make_controller("lqi"), [load_trajectory(traj)], SimConfig(),
                       record=[0]).run_metrics(0)
    before |= {"trajectory": "t.json", "vehicle": "cf21", "firmware": "thesis"}
    plain = _track(tmp_path)
    assert plain["plant"] == {"name": "nominal"}
    assert _same_flight(plain, before)
    assert _same_flight(_track(tmp_path, "--domain", "nominal", "--seed", "5"), before)
    (tmp_path / "zero.toml").write_text('name = "lab"\nlatency_s = 0.0\n')
    zero = _track(tmp_path, "--plant", "zero.toml")
    assert zero["plant"]["name"] == "lab"
    assert _same_flight(zero, before)


def test_nominal_avoid_and_swarm_reports_are_those_of_before(tmp_path):
    from agiletrack.control import make_controller
    from agiletrack.core.sim import SimConfig
    from agiletrack.experiments.avoid import AvoidConfig, run_trials
    from agiletrack.experiments.swarm import fly, make_scenario
    r = run_cli("avoid", "--trials", "1", "--out", "a", "--json", "--html", "a.html",
                cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "<title>avoid: lqi, seed 0," in (tmp_path / "a.html").read_text()  # its replay
    doc = json.loads(r.stdout)
    before = run_trials(lambda: make_controller("lqi"), 1, AvoidConfig(),
                        sim_config=SimConfig())
    assert doc["plant"] == {"name": "nominal"}
    for k in ("success_rate", "peak_speed_m_s", "peak_accel_m_s2", "median_peak_speed_m_s"):
        assert doc[k] == before[k], k
    assert doc["runs"][0]["goal_error_m"] == before["runs"][0]["goal_error_m"]
    r = run_cli("swarm", "--n", "2", "--out", "s", "--json", "--html", "s.html", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "<title>lqi: 2 vehicles through the 20 cm circle</title>" in \
        (tmp_path / "s.html").read_text()
    doc = json.loads(r.stdout)
    sw = fly(make_controller("lqi"), make_scenario(2), config=SimConfig())
    assert doc["plant"] == {"name": "nominal"}
    assert doc["vehicles"] == sw["vehicles"]
    assert doc["min_separation_m"] == sw["min_separation_m"]


# --------------------------------------------------------- off-nominal plant
def test_a_domain_is_flown_recorded_and_reproduced_from_its_record(tmp_path, traj):
    _in(tmp_path, traj)
    nominal = _track(tmp_path)
    real = _track(tmp_path, "--domain", "realistic")
    assert not _same_flight(real, nominal)
    rec = real["plant"]
    assert rec["name"] == "realistic" and rec["seed"] == 0
    assert plant_from_data(rec["model"]) == REALISTIC
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["plant"] == rec
    # the record is a plant file: flying it again gives the same flight
    (tmp_path / "again.json").write_text(json.dumps(rec["model"]))
    assert _same_flight(_track(tmp_path, "--plant", "again.json"), real)
    # the seed draws the vehicle: another seed, another flight; the same, the same
    assert _same_flight(_track(tmp_path, "--domain", "realistic"), real)
    other = _track(tmp_path, "--domain", "realistic", "--seed", "1")
    assert other["plant"]["seed"] == 1 and not _same_flight(other, real)


def test_a_file_without_a_name_is_named_after_the_file(tmp_path, traj):
    _in(tmp_path, traj)
    (tmp_path / "lab.toml").write_text("latency_s = 0.006\nwind_x_m_s = 0.3\n")
    doc = _track(tmp_path, "--plant", "lab.toml")
    assert doc["plant"]["name"] == "lab"
    assert doc["plant"]["model"]["latency_s"] == 0.006
    assert doc["plant"]["model"]["wind_x_m_s"] == 0.3


def test_compare_records_the_plant_and_every_tracker_flies_the_same_draws(tmp_path):
    (tmp_path / "lab.toml").write_text('name = "lab"\nposition_noise_m = {uniform = [0.0, 0.002]}\n'
                                       "added_mass_kg = 0.002\n")
    r = run_cli("compare", "--controllers", "lqi,lqr", "--n", "2", "--out", "c", "--plant",
                "lab.toml", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert json.loads((tmp_path / "c" / "metrics.json").read_text())["plant"] == doc["plant"]
    assert doc["plant"]["mass_scale"] == 1.0 and doc["plant"]["name"] == "lab"
    assert doc["plant"]["seed"] == 0
    assert plant_from_data(doc["plant"]["model"]) == PlantModel(
        name="lab", position_noise_m=uniform(0.0, 0.002), added_mass_kg=0.002)
    # run for run, the same as the library's batch under that plant and seed
    from agiletrack.control import make_controller
    from agiletrack.core.plant import load_plant
    from agiletrack.core.sim import SimConfig
    from agiletrack.experiments.runner import run_batch
    from agiletrack.reference.trajectory import thesis_suite
    res = run_batch(make_controller("lqi"), thesis_suite(2),
                    SimConfig(plant=load_plant(tmp_path / "lab.toml")), seed=0)
    runs = doc["controllers"]["lqi"]["runs"]
    assert [run["rms"] for run in runs] == [res.run_metrics(i)["rms"] for i in range(2)]


def test_swarm_and_avoid_record_the_plant(tmp_path):
    r = run_cli("swarm", "--n", "2", "--out", "s", "--domain", "realistic", "--seed", "2",
                "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["plant"]["name"] == "realistic" and doc["plant"]["seed"] == 2
    assert json.loads((tmp_path / "s" / "report.json").read_text())["plant"] == doc["plant"]
    r = run_cli("avoid", "--trials", "1", "--out", "a", "--domain", "realistic", "--json",
                cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert plant_from_data(doc["plant"]["model"]) == REALISTIC
    assert json.loads((tmp_path / "a" / "report.json").read_text())["plant"] == doc["plant"]


# ----------------------------------------------------------------------- sitl
def _last_pose(plant):
    """The sitl's last streamed pose of vehicle 0 and its true state, after 0.2 s."""
    import numpy as np

    from agiletrack.core.sim import SimConfig
    from agiletrack.hardware.sitl import (
        POSE_PORT_OFFSET,
        POSE_SUBSCRIBE,
        VirtualCrazyflies,
        unpack_pose,
    )
    port = free_port()
    srv = VirtualCrazyflies(1, port=port, config=SimConfig(plant=plant), seed=3)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        client.bind(("127.0.0.1", 0))
        client.sendto(POSE_SUBSCRIBE, ("127.0.0.1", port + POSE_PORT_OFFSET))
        summary = srv.serve(duration_s=0.2)
        client.setblocking(False)
        poses = []
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            try:
                poses.append(unpack_pose(client.recv(128)))
            except BlockingIOError:
                if poses:
                    break
                time.sleep(0.01)
        assert poses, "no pose streamed"
        return poses[-1], np.array(srv.sim.state[0]), summary
    finally:
        client.close()
        srv.close()


def test_the_sitl_streams_the_plant_s_sensing_and_records_it():
    import numpy as np

    from agiletrack.core.state import POS
    from agiletrack.hardware.sitl import quat_to_euler
    pose, true, summary = _last_pose(NOMINAL)
    assert summary["plant"] == {"name": "nominal"}
    assert np.array_equal(pose.pos_m, true[POS])
    noisy = PlantModel(name="noisy", position_noise_m=0.01, attitude_noise_deg=2.0)
    pose, true, summary = _last_pose(noisy)
    assert summary["plant"]["name"] == "noisy" and summary["plant"]["seed"] == 3
    err = np.abs(pose.pos_m - true[POS])
    assert np.all(err > 0) and np.all(err < 0.06)  # within 6 std of the noise
    att_deg = np.degrees(quat_to_euler(pose.quat_wxyz))
    assert np.any(np.abs(att_deg) > 1e-3) and np.all(np.abs(att_deg) < 12.0)


def test_sitl_command_takes_the_domain(tmp_path):
    r = run_cli("sitl", "--port", str(free_port()), "--duration-s", "0.1", "--domain",
                "realistic", "--seed", "4", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["plant"]["name"] == "realistic" and summary["plant"]["seed"] == 4
    assert "plant: realistic (seed 4" in r.stderr
