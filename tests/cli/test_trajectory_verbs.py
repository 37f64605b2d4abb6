"""``agiletrack trajectory convert``, ``scale`` and ``check --box`` as a user runs them."""

import json

import numpy as np
from helpers import cli_error_line, run_cli

from agiletrack.reference.trajectory import load_trajectory

# a published-style uav_trajectories file: a 2 s climb of 1 m from the take-off point
TAKEOFF = ("duration,x^0,x^1,x^2,x^3,x^4,x^5,x^6,x^7,y^0,y^1,y^2,y^3,y^4,y^5,y^6,y^7,"
           "z^0,z^1,z^2,z^3,z^4,z^5,z^6,z^7,yaw^0,yaw^1,yaw^2,yaw^3,yaw^4,yaw^5,yaw^6,yaw^7,\n"
           "2.0," + "0.000000, " * 16 + "0.000000, 0.000000, 0.000000, 2.128369, -3.133618, "
           "2.164124, -0.768719, 0.109821," + ", ".join(["0.000000"] * 8) + "\n")


def test_convert_check_and_scale(tmp_path):
    (tmp_path / "takeoff.csv").write_text(TAKEOFF)
    r = run_cli("trajectory", "convert", "takeoff.csv", "--out", "takeoff.json", "--json",
                cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["from"] == "poly" and doc["to"] == "bspline" and doc["max_deviation_m"] < 1e-4
    traj = load_trajectory(tmp_path / "takeoff.json")
    np.testing.assert_allclose(traj.evaluate(0.0)[0], [2.0, 2.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(traj.evaluate(2.0)[0], [2.0, 2.0, 2.0], atol=1e-3)

    # the take-off point on the ground, then 20 cm under it: the check names the ground
    r = run_cli("trajectory", "convert", "takeoff.csv", "--offset", "0,0,-1.2", "--out",
                "under.json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = run_cli("trajectory", "check", "under.json", cwd=tmp_path)
    line = cli_error_line(r, code=1)
    assert "goes below the ground at t=0.000 s: z = -0.200 m" in line
    assert run_cli("trajectory", "check", "under.json", "--box", "none",
                   cwd=tmp_path).returncode == 1  # the ground is checked without a box too
    assert run_cli("trajectory", "check", "takeoff.json", "--box", "1.9,1.9,0,2.1,2.1,1.5",
                   cwd=tmp_path).returncode == 1  # it climbs out of a 1.5 m box

    # back to the ecosystem's format, 1.5x slower: the file Crazyswarm flies
    r = run_cli("trajectory", "convert", "takeoff.json", "--out", "slow.csv", "--time-scale",
                "1.5", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    rows = (tmp_path / "slow.csv").read_text().splitlines()
    assert rows[0].startswith("duration,x^0") and len(rows[1].split(",")) == 33
    assert sum(float(row.split(",")[0]) for row in rows[1:]) == np.float64(3.0)

    # scaled to a margin: the printed factor is what was written
    r = run_cli("trajectory", "scale", "takeoff.json", "--out", "fast.json", "--margin", "0.1",
                "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert abs(doc["tightest_use"] - 0.9) < 2e-3
    assert load_trajectory(tmp_path / "fast.json").duration_s == np.float64(2.0) * doc["factor"]


def test_trajectory_verb_errors_are_one_line_naming_the_flag(tmp_path):
    (tmp_path / "takeoff.csv").write_text(TAKEOFF)
    cases = [
        (["convert", "takeoff.csv", "--out", "/proc/x.json"], "--out"),
        (["convert", "takeoff.csv", "--out", "x.txt"], "--out"),
        (["convert", "takeoff.csv", "--out", "x.json", "--offset", "1,2"], "--offset"),
        (["convert", "takeoff.csv", "--out", "x.json", "--control-points", "8"],
         "--control-points"),
        (["scale", "takeoff.csv", "--out", "x.json", "--margin", "0.5"], "--margin"),
        (["check", "takeoff.csv", "--box", "0,0,-1,4,4,2"], "--box"),
    ]
    for args, flag in cases:
        line = cli_error_line(run_cli("trajectory", *args, cwd=tmp_path), code=2)
        assert flag in line, (args, line)
    assert not list(tmp_path.glob("x.*"))  # nothing written
    (tmp_path / "bad.csv").write_text(TAKEOFF.replace("2.0,", "-2.0,", 1))
    line = cli_error_line(run_cli("trajectory", "check", "bad.csv", cwd=tmp_path), code=None)
    assert "bad.csv: row 2: duration must be > 0 s" in line
