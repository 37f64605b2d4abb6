"""The command line's printing helpers (agiletrack.cli.output)."""

from __future__ import annotations

from rich.console import Console

from agiletrack.cli.output import print_table


def test_print_table_keeps_units_in_brackets():
    """A unit such as ``[cm]`` is text, not rich markup (which would drop it)."""
    con = Console(record=True, width=120)
    print_table("title [s]", [["metric [cm]", "value [ms]"], ["x [cm]", "1.0 [2/3]"]], out=con)
    text = con.export_text()
    for s in ("title [s]", "metric [cm]", "value [ms]", "x [cm]", "1.0 [2/3]"):
        assert s in text, (s, text)


def test_progress_off_a_terminal_prints_periodic_lines(monkeypatch):
    """Redirected, a progress bar draws nothing: LazyProgress prints a line per task every
    PROGRESS_LINE_S seconds and a last one, so a long run does not look hung."""
    import io

    from rich.console import Console
    from rich.progress import BarColumn, TextColumn

    import agiletrack.cli.output as out
    monkeypatch.setattr(out, "PROGRESS_LINE_S", 0.0)
    buf = io.StringIO()
    con = Console(file=buf, force_terminal=False)
    with out.LazyProgress(TextColumn("{task.description}"), BarColumn(), console=con,
                          transient=True) as bars:
        task = bars.bar.add_task("cem x 10 runs", total=10)
        for k in range(0, 11, 5):
            bars.bar.update(task, completed=k)
        other = bars.bar.add_task("lqr x 10 runs", total=10)
        bars.bar.update(other, completed=3)
    lines = [line for line in buf.getvalue().splitlines() if line.strip()]
    assert lines[0].startswith("cem x 10 runs: 50 % (5/10), 0:00 elapsed")
    assert lines[1].startswith("cem x 10 runs: 100 % (10/10)") and "left" not in lines[1]
    assert lines[-1].startswith("lqr x 10 runs: done")
    assert len(lines) == 3


def test_a_compilation_is_said_once_and_counted():
    import numba

    from agiletrack.core import _jit, compiling  # _jit registers the listener
    assert _jit.numba.config.CACHE_DIR
    heard = []
    compiling.reset()
    compiling.announce(heard.append)
    try:
        @numba.njit
        def inner(x):
            return x + 1

        @numba.njit
        def outer(x):
            return inner(x) * 2

        assert outer(1) == 4 and outer(2.5) == 7.0  # two signatures: two compilations
    finally:
        compiling.announce(None)
    assert len(heard) == 1 and heard[0].startswith("compiling agiletrack's numba kernels")
    kernels, seconds = compiling.compiled()
    assert kernels == 2 and seconds > 0  # inner compiles inside outer's: counted with it
    compiling.reset()


def test_the_command_line_says_a_cold_cache_compiles_and_a_warm_one_is_silent(tmp_path):
    import subprocess

    from helpers import CLI, cli_env
    env = {**cli_env(), "AGILETRACK_COMPILE_NOTE": "1", "NUMBA_CACHE_DIR": str(tmp_path)}

    def limits():
        r = subprocess.run([*CLI, "limits"], capture_output=True, text=True, env=env,
                           timeout=120, check=False)
        assert r.returncode == 0, r.stderr
        return r.stderr.splitlines()
    first = limits()  # a fresh cache: its kernels compile
    assert len(first) == 2, first
    assert first[0].startswith("agiletrack: note: compiling agiletrack's numba kernels")
    assert str(tmp_path) in first[0]
    assert first[1].startswith("agiletrack: note: compiled ") and "kernels in" in first[1]
    assert limits() == []  # now loaded from the cache: nothing said
