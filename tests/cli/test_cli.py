"""Tests of the ``agiletrack`` command line (docs/spec.md §7), run as users run it:
in a subprocess (``python -m agiletrack.cli ...`` and the console script),
in a temporary folder.

The contracts checked: every verb has ``--help``; ``--json`` prints exactly
one JSON document on stdout; errors are one line on stderr naming the file,
field and problem, with a non-zero exit and no traceback; nothing is left
half-written.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import cli_env, cli_error_line, run_cli

TIMEOUT_S = 180  # per command; the first run may compile numba kernels
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
LOG_HEADER = ("t,x,y,z,vx,vy,vz,phi,theta,psi,p,q,r,rpm1,rpm2,rpm3,rpm4,"
              "sp_roll_deg,sp_pitch_deg,sp_yawrate_deg_s,sp_thrust_pwm,"
              "ref_x,ref_y,ref_z,ref_vx,ref_vy,ref_vz,ref_yaw")
RMS_KEYS = {"x_cm", "y_cm", "z_cm", "vx_cm_s", "vy_cm_s", "vz_cm_s", "pos_cm"}
METRICS_KEYS = {"controller", "n_runs", "rms", "max_pos_error_cm", "crashed", "out_of_bounds",
                "ref_peak_accel_m_s2", "ref_peak_speed_m_s", "control_ms"}
PHYSICS_DT_S = 0.002   # default --physics-hz 500
CONTROL_DT_S = 0.01    # default --control-hz 100


# ------------------------------------------------------------------ helpers
def run(*args, cwd) -> tuple[int, str, str]:
    """``agiletrack ARGS...`` in ``cwd``; returns (exit code, stdout, stderr)."""
    p = run_cli(*args, cwd=cwd, timeout_s=TIMEOUT_S)
    return p.returncode, p.stdout, p.stderr


def one_json(stdout: str):
    """Exactly one JSON document (json.loads refuses trailing data)."""
    assert stdout.strip(), "expected a JSON document on stdout, got nothing"
    return json.loads(stdout)


def assert_clean_error(rc, out, err, *words, stdout_empty=True) -> str:
    """Non-zero exit, one non-empty stderr line containing every word, no traceback."""
    line = cli_error_line(subprocess.CompletedProcess((), rc, out, err), code=None)
    for w in words:
        assert w.lower() in line.lower(), f"{w!r} not in {line!r}"
    if stdout_empty:
        assert out == "", f"unexpected stdout {out!r}"
    return line


def dot_files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob(".*"))


# ----------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict:
    """A valid trajectory (seed 7), its 4x-faster infeasible twin and the bad files."""
    d = tmp_path_factory.mktemp("traj")
    rc, out, err = run("trajectory", "random", "--seed", 7, "--out", "t.json", "--json", cwd=d)
    assert rc == 0, err
    doc = json.loads((d / "t.json").read_text())
    text = json.dumps(doc)

    def write(name, content):
        (d / name).write_text(content if isinstance(content, str) else json.dumps(content))
        return d / name

    k = list(doc["knots"])
    k[7], k[8] = k[8], k[7]  # interior knots out of order
    a_cp = repr(doc["control_points"][2][0])
    a_knot = repr(doc["knots"][7])
    assert a_cp in text and a_knot in text
    return {
        "dir": d, "doc": doc, "random_stdout": out,
        "valid": d / "t.json",
        "fast": write("fast.json", {**doc, "knots": [u / 4 for u in doc["knots"]]}),
        "bad_json": write("bad.json", '{"format": "agiletrack.bspline/1", "knots": [0, '),
        "bad_format": write("fmt.json", {**doc, "format": "agiletrack.bspline/2"}),
        "bad_len": write("len.json", {**doc, "knots": doc["knots"][:-1]}),
        "decreasing": write("dec.json", {**doc, "knots": k}),
        "nan": write("nan.json", text.replace(a_cp, "NaN", 1)),
        "inf": write("inf.json", text.replace(a_knot, "Infinity", 1)),
        "two_d": write("twod.json", {**doc, "control_points":
                                     [p[:2] for p in doc["control_points"]]}),
    }


def copy_in(src: Path, folder: Path) -> str:
    shutil.copy(src, folder / src.name)
    return src.name


@pytest.fixture(scope="module")
def tracked(files, tmp_path_factory) -> dict:
    """One ``track --json --log --out`` run of the valid trajectory."""
    d = tmp_path_factory.mktemp("track")
    name = copy_in(files["valid"], d)
    rc, out, err = run("track", "--trajectory", name, "--controller", "pid", "--json",
                       "--log", "log.csv", "--out", "outdir", "--html", "replay.html", cwd=d)
    return {"dir": d, "rc": rc, "out": out, "err": err}


# ------------------------------------------------------------------- --help
@pytest.mark.parametrize("verb", [
    [], ["limits"], ["trajectory"], ["trajectory", "random"], ["trajectory", "check"],
    ["trajectory", "show"], ["track"], ["compare"], ["bench"], ["firmware"],
    ["firmware", "show"], ["firmware", "step"]], ids=" ".join)
def test_help(verb, tmp_path):
    rc, out, err = run(*verb, "--help", cwd=tmp_path)
    assert rc == 0, err
    assert out.startswith("Usage: agiletrack " + " ".join(verb)), out
    assert "--help" in out
    assert "Traceback" not in err


# ------------------------------------------------------------------- limits
def test_limits_json(tmp_path):
    rc, out, err = run("limits", "--json", cwd=tmp_path)
    assert rc == 0, err
    doc = one_json(out)
    assert doc["hover_rpm"] == pytest.approx(16249, abs=1)
    assert doc["hover_pwm"] == pytest.approx(45358, abs=1)
    assert doc["max_forward_speed_m_s"] == pytest.approx(7.36, abs=0.005)
    assert doc["a_max_at_0_7_m_s_m_s2"] == pytest.approx(7.05, abs=0.005)
    assert doc["max_climb_rate_m_s"] == pytest.approx(4.19, abs=0.005)


def test_limits_table(tmp_path):
    rc, out, err = run("limits", cwd=tmp_path)
    assert rc == 0, err
    assert "hover RPM" in out and "16249" in out


# --------------------------------------------------------------- trajectory
def test_random_then_check(files, tmp_path):
    doc = one_json(files["random_stdout"])
    assert doc["file"] == "t.json" and doc["seed"] == 7 and doc["feasible"] is True
    name = copy_in(files["valid"], tmp_path)
    rc, out, err = run("trajectory", "check", name, cwd=tmp_path)
    assert rc == 0, err
    assert "feasible" in out
    rc, out, err = run("trajectory", "check", name, "--json", cwd=tmp_path)
    assert rc == 0, err
    doc = one_json(out)
    assert doc["feasible"] is True and doc["first_violation"] is None
    assert doc["duration_s"] > 0


def test_random_is_deterministic(files, tmp_path):
    rc, _, err = run("trajectory", "random", "--seed", 7, "--out", "again.json", cwd=tmp_path)
    assert rc == 0, err
    assert (tmp_path / "again.json").read_bytes() == files["valid"].read_bytes()


def test_show_writes_png(files, tmp_path):
    name = copy_in(files["valid"], tmp_path)
    rc, _, err = run("trajectory", "show", name, "--out", "t.png", cwd=tmp_path)
    assert rc == 0, err
    assert (tmp_path / "t.png").read_bytes()[:8] == PNG_MAGIC
    assert dot_files(tmp_path) == []


# -------------------------------------------------------------------- track
def test_track_json(tracked):
    assert tracked["rc"] == 0, tracked["err"]
    doc = one_json(tracked["out"])
    assert doc.keys() >= METRICS_KEYS
    assert doc["controller"] == "pid" and doc["n_runs"] == 1
    assert set(doc["rms"]) == RMS_KEYS
    assert all(math.isfinite(v) and v >= 0 for v in doc["rms"].values())
    assert {"mean", "p99"} <= doc["control_ms"].keys()
    assert doc["crashed"] in (False, 0) and doc["out_of_bounds"] in (False, 0)
    assert doc["firmware"] == "thesis"  # the default preset, recorded


def test_track_log_csv(tracked, files):
    assert tracked["rc"] == 0, tracked["err"]
    log = tracked["dir"] / "log.csv"
    assert log.read_text().splitlines()[0] == LOG_HEADER
    data = np.loadtxt(log, delimiter=",", skiprows=1, ndmin=2)
    assert data.shape[1] == len(LOG_HEADER.split(","))
    assert np.all(np.isfinite(data))
    t = data[:, 0]
    np.testing.assert_allclose(np.diff(t), PHYSICS_DT_S, atol=1e-6)
    # one row per physics step over the flown control steps (the trajectory's span)
    duration = files["doc"]["knots"][-1] - files["doc"]["knots"][0]
    steps = math.floor(duration / CONTROL_DT_S + 1e-9) * round(CONTROL_DT_S / PHYSICS_DT_S)
    assert data.shape[0] == steps
    assert t[0] == pytest.approx(PHYSICS_DT_S)
    assert abs(t[-1] - duration) < CONTROL_DT_S
    # the reference beside the state: the trajectory at that time
    from agiletrack.reference.trajectory import load_trajectory
    traj = load_trajectory(files["valid"])
    ref = traj.reference(traj.t_start_s + t)
    np.testing.assert_allclose(data[:, 21:24], ref["pos_m"], rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(data[:, 24:27], ref["vel_m_s"], rtol=1e-8, atol=1e-8)
    assert np.all(data[:, 27] == traj.yaw_rad)
    assert np.abs(data[:, 1:4] - data[:, 21:24]).max() < 1.0  # pid flies within 1 m of it
    assert np.abs(data[:, 1:4] - data[:, 21:24]).max() > 1e-4


def test_track_out_folder(tracked):
    assert tracked["rc"] == 0, tracked["err"]
    out = tracked["dir"] / "outdir"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics == one_json(tracked["out"])
    assert (out / "tracking.png").read_bytes()[:8] == PNG_MAGIC
    page = (tracked["dir"] / "replay.html").read_text()  # --html: the replay beside
    assert "<title>" + tracked_name(tracked) + ": pid</title>" in page
    assert dot_files(tracked["dir"]) == []


def tracked_name(tracked) -> str:
    return json.loads((tracked["dir"] / "outdir" / "metrics.json").read_text())["trajectory"]


def test_html_is_checked_before_any_work(files, tmp_path):
    name = copy_in(files["valid"], tmp_path)
    rc, out, err = run("track", "--trajectory", name, "--html", "/proc/replay.html",
                       "--out", "o", cwd=tmp_path)
    line = assert_clean_error(rc, out, err, "--html", "/proc/replay.html")
    assert not (tmp_path / "o").exists(), line
    # without plotly: the extra named, before any flight
    blocked = ("import sys; sys.modules['plotly'] = None; from agiletrack.cli import main; "
               "main()")
    r = subprocess.run([sys.executable, "-c", blocked, "track", "--trajectory", name,
                        "--html", "r.html", "--out", "o"], cwd=tmp_path, capture_output=True,
                       env=cli_env(),
                       text=True, timeout=120, check=False)
    line = assert_clean_error(r.returncode, r.stdout, r.stderr, "--html",
                              "pip install \"agiletrack[replay]\"")
    assert not (tmp_path / "o").exists() and not (tmp_path / "r.html").exists(), line


def test_track_table_output(files, tmp_path):
    name = copy_in(files["valid"], tmp_path)
    rc, out, err = run("track", "--trajectory", name, "--no-figure", "--out", "o", cwd=tmp_path)
    assert rc == 0, err
    assert "pos_cm" in out and "metrics.json" in out
    assert (tmp_path / "o" / "metrics.json").exists()
    assert not (tmp_path / "o" / "tracking.png").exists()


# ---------------------------------------------------------------- bad input
BAD_FILES = [  # (fixture key, words the one-line error must contain)
    ("bad_json", ["bad.json", "json"]),
    ("bad_format", ["fmt.json", "format"]),
    ("bad_len", ["len.json", "knots", "len(control_points) + degree + 1"]),
    ("decreasing", ["dec.json", "knots", "decreasing"]),
    ("nan", ["nan.json", "control_points", "NaN"]),
    ("inf", ["inf.json", "knots", "infinite"]),
    ("two_d", ["twod.json", "control_points", "3"]),
]


@pytest.mark.parametrize("key,words", BAD_FILES, ids=[k for k, _ in BAD_FILES])
def test_bad_file_check(files, key, words, tmp_path):
    name = copy_in(files[key], tmp_path)
    rc, out, err = run("trajectory", "check", name, cwd=tmp_path)
    assert rc == 2
    assert_clean_error(rc, out, err, *words)


@pytest.mark.parametrize("key,words", BAD_FILES[:4], ids=[k for k, _ in BAD_FILES[:4]])
def test_bad_file_track(files, key, words, tmp_path):
    name = copy_in(files[key], tmp_path)
    rc, out, err = run("track", "--trajectory", name, "--json", "--log", "log.csv",
                       "--out", "o", cwd=tmp_path)
    assert_clean_error(rc, out, err, *words)
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def test_missing_file(tmp_path):
    for args in (["trajectory", "check", "nope.json"], ["trajectory", "show", "nope.json"],
                 ["track", "--trajectory", "nope.json", "--json"]):
        rc, out, err = run(*args, cwd=tmp_path)
        assert_clean_error(rc, out, err, "nope.json", "no such file")
    assert list(tmp_path.iterdir()) == []


def test_unknown_controller_track(files, tmp_path):
    name = copy_in(files["valid"], tmp_path)
    rc, out, err = run("track", "--trajectory", name, "--controller", "nosuch", "--json",
                       "--log", "log.csv", "--out", "o", cwd=tmp_path)
    assert_clean_error(rc, out, err, "controller", "nosuch", "pid")
    # nothing half-written
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]
    assert dot_files(tmp_path) == []


def test_unknown_controller_compare(tmp_path):
    rc, out, err = run("compare", "--controllers", "pid,nosuch", "--n", 1, "--out", "rep",
                       "--json", cwd=tmp_path)
    assert_clean_error(rc, out, err, "--controllers", "nosuch")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("n", ["0", "-3"])
def test_compare_bad_n(n, tmp_path):
    rc, out, err = run("compare", "--n", n, "--out", "rep", "--json", cwd=tmp_path)
    assert_clean_error(rc, out, err, "--n", n)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args, words", [
    (["track", "--trajectory", "t.json", "--physics-hz", "7", "--out", "o"],
     ["--physics-hz", "SimConfig.physics_hz", "got 7"]),
    (["compare", "--n", "1", "--controllers", "pid", "--mass-scale", "0", "--out", "o"],
     ["--mass-scale", "mass_kg", "> 0"]),
    (["train", "ppo", "--out", "o", "--n-envs", "0"], ["--n-envs", "got 0"]),
], ids=["physics-hz", "mass-scale", "n-envs"])
def test_a_bad_field_names_its_flag_before_any_work(args, words, files, tmp_path):
    assert copy_in(files["valid"], tmp_path) == "t.json"
    rc, out, err = run(*args, cwd=tmp_path)
    assert rc == 2
    assert_clean_error(rc, out, err, *words)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.json"]


def test_track_infeasible_refused(files, tmp_path):
    name = copy_in(files["fast"], tmp_path)
    rc, out, err = run("track", "--trajectory", name, "--json", "--log", "log.csv",
                       "--out", "o", cwd=tmp_path)
    line = assert_clean_error(rc, out, err, name, "infeasible", "horizontal_accel",
                              "--allow-infeasible")
    assert "t=" in line  # names the time of the violation
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]
    assert dot_files(tmp_path) == []


def test_track_allow_infeasible(files, tmp_path):
    name = copy_in(files["fast"], tmp_path)
    rc, out, err = run("track", "--trajectory", name, "--allow-infeasible", "--no-figure",
                       "--json", "--out", "o", cwd=tmp_path)
    assert rc == 0, err
    doc = one_json(out)
    assert doc["ref_peak_accel_m_s2"] > 7.2  # beyond a_max at rest: really infeasible
    assert (tmp_path / "o" / "metrics.json").exists()


def test_check_infeasible(files, tmp_path):
    name = copy_in(files["fast"], tmp_path)
    rc, out, err = run("trajectory", "check", name, cwd=tmp_path)
    assert rc == 1
    assert_clean_error(rc, out, err, name, "infeasible", "horizontal_accel")
    rc, out, err = run("trajectory", "check", name, "--json", cwd=tmp_path)
    assert rc == 1
    assert_clean_error(rc, out, err, "horizontal_accel", stdout_empty=False)
    doc = one_json(out)
    assert doc["feasible"] is False
    assert doc["first_violation"]["constraint"] == "horizontal_accel"
    assert doc["first_violation"]["margin"] < 0


# ----------------------------------------------------- nothing half-written
def test_random_out_folder_holds_only_the_file(tmp_path):
    (tmp_path / "sub").mkdir()
    rc, _, err = run("trajectory", "random", "--seed", 3, "--out", "sub/t.json", cwd=tmp_path)
    assert rc == 0, err
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["t.json"]
    rc, _, err = run("trajectory", "check", "sub/t.json", cwd=tmp_path)
    assert rc == 0, err


def test_random_out_missing_folder(tmp_path):
    rc, _out, err = run("trajectory", "random", "--seed", 3, "--out", "new/t.json",
                       cwd=tmp_path)
    assert rc == 0, err
    assert [p.name for p in (tmp_path / "new").iterdir()] == ["t.json"]


def test_written_files_respect_umask(tmp_path):
    mask = os.umask(0)
    os.umask(mask)
    rc, _, err = run("trajectory", "random", "--seed", 3, "--out", "t.json", cwd=tmp_path)
    assert rc == 0, err
    assert stat.S_IMODE((tmp_path / "t.json").stat().st_mode) == 0o666 & ~mask


def test_decreasing_knots_message_plain_numbers(files, tmp_path):
    name = copy_in(files["decreasing"], tmp_path)
    rc, out, err = run("trajectory", "check", name, cwd=tmp_path)
    line = assert_clean_error(rc, out, err, "knots", "decreasing")
    assert "np." not in line


# ------------------------------------------------------------------ compare
def test_compare_report(tmp_path):
    rc, out, err = run("compare", "--n", 2, "--controllers", "pid", "--out", "rep", "--json",
                       "--run", 1, "--html", "run1.html", cwd=tmp_path)
    assert rc == 0, err
    assert "<title>run 1 of 2 runs of the thesis suite" in (tmp_path / "run1.html").read_text()
    assert "Traceback" not in err
    doc = one_json(out)
    pid = doc["controllers"]["pid"]
    assert pid["n_runs"] == 2
    assert len(pid["runs"]) == 2
    assert pid.keys() >= METRICS_KEYS and set(pid["rms"]) == RMS_KEYS
    for r in pid["runs"]:
        assert r.keys() >= METRICS_KEYS and r["n_runs"] == 1
    rep = tmp_path / "rep"
    assert sorted(p.name for p in rep.iterdir()) == sorted(
        ["summary.md", "summary.csv", "metrics.json", "tracking.png", "rms_distribution.png",
         "shards"])  # the finished shards, for --resume (docs/cluster.md)
    metrics = json.loads((rep / "metrics.json").read_text())
    assert metrics["controllers"]["pid"]["rms"] == pid["rms"]
    assert metrics == doc
    assert doc["firmware"] == "thesis"  # the default preset, recorded
    assert (rep / "summary.csv").read_text().startswith("controller,n_runs")
    assert "|" in (rep / "summary.md").read_text()
    assert "Firmware preset: `thesis`" in (rep / "summary.md").read_text()
    for png in ("tracking.png", "rms_distribution.png"):
        assert (rep / png).read_bytes()[:8] == PNG_MAGIC
    assert dot_files(tmp_path) == []


def test_compare_reports_are_one_run_or_none(tmp_path):
    """A run killed mid-way leaves the old report whole; a run beside another on the
    same --out fails at once naming it; a folder of the user's is never replaced."""
    import signal

    from helpers import CLI

    from agiletrack.core._io import run_lock
    rc, _, err = run("compare", "--n", 1, "--controllers", "pid", "--out", "rep", cwd=tmp_path)
    assert rc == 0, err
    rep = tmp_path / "rep"
    # the report's files (shards/ holds the latest job's finished shards, for --resume)
    old = {p.name: p.read_bytes() for p in rep.iterdir() if p.is_file()}
    p = subprocess.Popen([*CLI, "compare", "--n", "200", "--controllers", "pid,lqr", "--out",
                          "rep"], cwd=tmp_path, env=cli_env(), stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + TIMEOUT_S
        while not list(tmp_path.glob(".rep.tmp-*")):  # under way
            assert p.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(1.0)
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        p.kill()
    assert {p.name: p.read_bytes() for p in rep.iterdir() if p.is_file()} == old
    with run_lock(rep):
        rc, out, err = run("compare", "--n", 1, "--controllers", "pid", "--out", "rep",
                           cwd=tmp_path)
    assert_clean_error(rc, out, err, "rep", "in use by another run (process")
    (tmp_path / "notes.txt").write_text("mine")
    rc, out, err = run("compare", "--n", 1, "--controllers", "pid", "--out", ".",
                       cwd=tmp_path)
    assert_clean_error(rc, out, err, "is the working folder")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine")
    rc, out, err = run("compare", "--n", 1, "--controllers", "pid", "--out", "mine",
                       cwd=tmp_path)
    assert_clean_error(rc, out, err, "holds 'notes.txt'", "which this report does not write")
    assert (tmp_path / "notes.txt").read_text() == "mine"
    shutil.rmtree(tmp_path / "mine")
    rc, _, err = run("compare", "--n", 1, "--controllers", "pid", "--out", "rep", cwd=tmp_path)
    assert rc == 0, err
    assert dot_files(tmp_path) == []  # the killed run's temporary folder went with this run


def test_compare_wall_stop_suite(tmp_path):
    from agiletrack.reference.trajectory import wall_stop_suite
    rc, out, err = run("compare", "--n", 2, "--controllers", "cem", "--suite", "wall-stop",
                       "--out", "rep", "--json", cwd=tmp_path)
    assert rc == 0, err
    doc = one_json(out)
    assert doc["suite"]["name"] == "wall-stop"
    seeds = wall_stop_suite(2)[1]
    assert [r["seed"] for r in doc["controllers"]["cem"]["runs"]] == seeds
    md = (tmp_path / "rep" / "summary.md").read_text()
    assert "wall-stop" in md
    # the thesis printed nothing for this suite: no thesis columns beside it
    assert "(thesis)" not in md and all("(thesis)" not in c for c in doc["table"][0])
    # the stress runs stop 0.5 mm from a wall, and cem (box-aware) stays in
    assert doc["controllers"]["cem"]["out_of_bounds"] == 0


def test_compare_policy_needs_ppo(tmp_path):
    rc, _, err = run("compare", "--n", 1, "--controllers", "pid", "--policy", "x.npz",
                       "--out", "rep", cwd=tmp_path)
    assert rc != 0 and "--policy" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "rep").exists()


# ----------------------------------------------------------- import is light
def test_import_is_light(tmp_path):
    code = ("import agiletrack, sys; print(sorted(m for m in sys.modules "
            "if m.split('.')[0] in ('torch','matplotlib','numba','scipy')))")
    p = subprocess.run([sys.executable, "-c", code], check=False, cwd=tmp_path, capture_output=True,
                       text=True, timeout=TIMEOUT_S, env=cli_env())
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "[]"


def test_console_script_help_is_fast(tmp_path):
    script = Path(sys.executable).parent / "agiletrack"
    if not script.exists():
        pytest.skip("console script not installed next to this interpreter")
    t0 = time.perf_counter()
    p = subprocess.run([str(script), "--help"], check=False, cwd=tmp_path, capture_output=True,
                       text=True, timeout=TIMEOUT_S, env=cli_env())
    wall = time.perf_counter() - t0
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("Usage: agiletrack")
    assert wall < 3.0, f"agiletrack --help took {wall:.2f} s"
