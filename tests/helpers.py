"""Helpers shared by the test folders (on the import path through ``pythonpath`` in
pyproject): the command line run as a user runs it, and the check of a deliberate
error (a non-zero exit, one line on stderr, no traceback)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys

CLI = [sys.executable, "-m", "agiletrack.cli"]
CLI_TIMEOUT_S = 180.0  # per command; the first run of a kernel may compile it


def cli_env() -> dict:
    """The environment of a command under test: no display needed for figures."""
    env = dict(os.environ)
    env["MPLBACKEND"] = "Agg"
    # what a command prints must not depend on the kernel cache's state (a cold cache adds
    # the compile notes, tested in tests/cli/test_output.py)
    env["AGILETRACK_COMPILE_NOTE"] = "0"
    return env


def run_cli(*args, cwd=None, timeout_s: float = CLI_TIMEOUT_S) -> subprocess.CompletedProcess:
    """``agiletrack ARGS...`` in a subprocess (text output captured, never raises on
    a non-zero exit)."""
    return subprocess.run([*CLI, *map(str, args)], check=False, cwd=cwd, capture_output=True,
                          text=True, timeout=timeout_s, env=cli_env())


def cli_error_line(r: subprocess.CompletedProcess, *, code: int | None) -> str:
    """The one stderr line of a command that failed on purpose, after checking it: exit
    ``code`` (any non-zero exit when ``None``), no traceback on either stream, exactly one
    non-blank line on stderr."""
    shown = f"\nexit={r.returncode}\nstdout={r.stdout!r}\nstderr={r.stderr!r}"
    if code is None:
        assert r.returncode != 0, "expected a failure, got exit 0" + shown
    else:
        assert r.returncode == code, f"expected exit {code}" + shown
    assert "Traceback" not in r.stdout and "Traceback" not in r.stderr, shown
    lines = r.stderr.strip("\n").splitlines()
    assert len(lines) == 1 and lines[0].strip(), "expected one stderr line" + shown
    return lines[0]


def free_port() -> int:
    """A UDP port whose pose port (the sitl's offset above it) is free too."""
    from agiletrack.hardware.sitl import POSE_PORT_OFFSET
    for _ in range(200):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            p = s.getsockname()[1]
        if p + POSE_PORT_OFFSET > 65535:
            continue
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a, \
                    socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
                a.bind(("127.0.0.1", p))
                b.bind(("127.0.0.1", p + POSE_PORT_OFFSET))
        except OSError:
            continue
        return p
    raise RuntimeError("no free UDP port pair")


def comparison_figures(doc: dict) -> dict:
    """A comparison document without what may differ between two runs of the same job:
    its timings (``control_ms``) and its ``cluster`` record (docs/cluster.md)."""
    import json
    doc = json.loads(json.dumps(doc))
    doc.pop("cluster")
    for c in doc["controllers"].values():
        c.pop("control_ms")
        for r in c["runs"]:
            r.pop("control_ms")
    return doc
