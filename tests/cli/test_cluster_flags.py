"""--backend, --address, --shard-runs, --resume and train ppo --sweep at the command line:
bad input is one line and exit 2 before any work, nothing written, no Ray left running."""

import socket

import pytest
from helpers import cli_error_line, run_cli

pytest.importorskip("ray")


def _dead_address() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"127.0.0.1:{s.getsockname()[1]}"  # closed once the block ends: nobody listens


@pytest.mark.parametrize("verb", [
    ["compare", "--controllers", "pid", "--n", "2"],
    ["robustness", "--controllers", "pid", "--n", "2"],
    ["avoid", "--trials", "1"],
])
def test_an_unreachable_address_is_one_line_before_any_work(verb, tmp_path):
    r = run_cli(*verb, "--backend", "ray", "--address", _dead_address(),
                "--out", tmp_path / "rep")
    line = cli_error_line(r, code=2)
    assert "no Ray head answers there" in line
    assert not (tmp_path / "rep").exists()


@pytest.mark.parametrize("args, flag", [
    (["--address", "127.0.0.1:6379"], "--address"),  # without --backend ray
    (["--backend", "slurm"], "--backend"),
    (["--backend", "ray", "--address", "head:port"], "--address"),
    (["--shard-runs", "0"], "--shard-runs"),
])
def test_bad_cluster_flags_are_one_line(args, flag, tmp_path):
    r = run_cli("compare", "--controllers", "pid", "--n", "2", *args, "--out", tmp_path / "rep")
    assert flag in cli_error_line(r, code=2)
    assert not (tmp_path / "rep").exists()


def test_a_port_is_never_guessed(tmp_path):
    r = run_cli("compare", "--controllers", "pid", "--n", "2", "--backend", "ray", "--address",
                "127.0.0.1", "--out", tmp_path / "rep")
    assert "--address" in cli_error_line(r, code=2) and "HOST:PORT" in r.stderr


def test_a_resumed_job_says_what_it_kept(tmp_path):
    out = tmp_path / "rep"
    assert run_cli("compare", "--controllers", "pid", "--n", "2", "--out", out).returncode == 0
    r = run_cli("compare", "--controllers", "pid", "--n", "2", "--out", out, "--resume")
    assert r.returncode == 0, r.stderr
    assert "agiletrack: resumed: 1 of 1 shards kept from the report folder, 0 run" in r.stderr


def test_resume_of_another_job_is_one_line_and_keeps_the_report(tmp_path):
    out = tmp_path / "rep"
    assert run_cli("compare", "--controllers", "pid", "--n", "2", "--out", out).returncode == 0
    before = sorted(p.name for p in out.rglob("*"))
    r = run_cli("compare", "--controllers", "pid", "--n", "3", "--resume", "--out", out)
    line = cli_error_line(r, code=2)
    assert line.startswith("agiletrack: error: --resume:") and "differs in n" in line
    assert sorted(p.name for p in out.rglob("*")) == before


@pytest.mark.parametrize("text, problem", [
    ("bogus = 1\n[space]\nseed = [0]\n", "unknown key bogus"),
    ("[space]\nseed = []\n", "space.seed: an empty list"),
    ("[space]\nlrate = [1]\n", "space.lrate: not a training configuration field"),
])
def test_a_bad_sweep_file_is_one_line_and_nothing_is_written(text, problem, tmp_path):
    f = tmp_path / "sweep.toml"
    f.write_text(text)
    r = run_cli("train", "ppo", "--sweep", f, "--out", tmp_path / "sw")
    line = cli_error_line(r, code=2)
    assert problem in line and str(f) in line
    assert not (tmp_path / "sw").exists()


def test_a_sweep_takes_no_configuration_flag(tmp_path):
    f = tmp_path / "sweep.toml"
    f.write_text("[space]\nseed = [0]\n")
    r = run_cli("train", "ppo", "--sweep", f, "--steps", "1000", "--out", tmp_path / "sw")
    assert "put --steps as total_steps under its [fixed] table" in cli_error_line(r, code=2)
    r = run_cli("train", "ppo", "--sweep", f, "--overwrite", "--out", tmp_path / "sw")
    assert "--overwrite: not for a sweep" in cli_error_line(r, code=2)
    r = run_cli("train", "ppo", "--sweep", f, "--address", _dead_address(),
                "--out", tmp_path / "sw")
    assert "no Ray head answers there" in cli_error_line(r, code=2)
    r = run_cli("train", "ppo", "--address", "127.0.0.1:1", "--out", tmp_path / "sw")
    assert "--address" in cli_error_line(r, code=2)
    assert not (tmp_path / "sw").exists()
