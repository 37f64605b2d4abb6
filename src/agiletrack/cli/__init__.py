"""The ``agiletrack`` command line: parses, calls library functions, prints.

One module per verb group: :mod:`~agiletrack.cli.info` (``limits``),
:mod:`~agiletrack.cli.firmware` (``firmware show``, ``firmware step``),
:mod:`~agiletrack.cli.trajectory` (``trajectory``), :mod:`~agiletrack.cli.run`
(``track``, ``compare``), :mod:`~agiletrack.cli.scenarios` (``swarm``, ``avoid``),
:mod:`~agiletrack.cli.learn` (``train``), :mod:`~agiletrack.cli.perf` (``bench``),
:mod:`~agiletrack.cli.hardware` (``sitl``, ``fly``); shared pieces in
:mod:`~agiletrack.cli.options` (flags to library inputs, library defaults),
:mod:`~agiletrack.cli.output` (JSON, tables, progress) and
:mod:`~agiletrack.cli.errors` (error lines, the field-to-flag table).

Every verb that prints results accepts ``--json`` and then prints exactly one
JSON document on stdout.  Exit codes:

- 0: done;
- 1: ``trajectory check`` found the trajectory infeasible, or ``fly`` ended the
  flight early (one line on stderr says why);
- 2: bad input: a deliberate error of the library
  (:class:`~agiletrack.core.errors.AgiletrackError`), a file that cannot be read or
  written (:class:`OSError`) or a usage error; one line ``agiletrack: error: ...``
  on stderr naming the flag, file or field, no traceback;
- 3: a bug (any other exception): Python's traceback, then one line asking for a
  report with it;
- 130: interrupted (Ctrl-C).
"""

from __future__ import annotations

import sys
import traceback

import click

from agiletrack.cli import firmware, hardware, info, learn, perf, run, scenarios, trajectory
from agiletrack.cli.errors import (
    BUG_REPORT,
    EXIT_ABORTED,
    EXIT_BAD_INPUT,
    EXIT_BUG,
    one_line,
    user_message,
)
from agiletrack.cli.robustness import robustness
from agiletrack.core.errors import AgiletrackError


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="agiletrack")
def cli():
    """High-speed trajectory tracking for the Crazyflie 2.1: simulator, firmware
    attitude stack, B-spline trajectories, trackers and their comparison."""


for _command in (info.limits, firmware.firmware, trajectory.trajectory, run.track, run.compare,
                 scenarios.swarm, scenarios.avoid, learn.train, perf.bench, hardware.sitl,
                 hardware.fly, robustness):
    cli.add_command(_command)


def _bad_input(text: str):
    click.echo(f"agiletrack: error: {one_line(text)}", err=True)
    sys.exit(EXIT_BAD_INPUT)


def _note(text: str) -> None:
    click.echo(f"agiletrack: note: {text}", err=True)


# decision: AGILETRACK_COMPILE_NOTE=0 silences the compile notes (the tests set it, so that
# what a command prints does not depend on the state of the kernel cache)
COMPILE_NOTE_ENV = "AGILETRACK_COMPILE_NOTE"


def main(argv=None) -> None:
    """Console entry point: bad input is one line and exit 2; a bug is its traceback
    and a request to report it, exit 3 (module doc).  The first kernel compilation of
    a run is said on stderr, and at a successful end how many compiled in how long
    (:mod:`agiletrack.core.compiling`)."""
    import os

    from agiletrack.core import compiling
    notes = os.environ.get(COMPILE_NOTE_ENV, "1") != "0"
    if notes:
        compiling.announce(_note)
    try:
        rv = cli.main(args=argv, prog_name="agiletrack", standalone_mode=False)
    except click.exceptions.Exit as e:
        sys.exit(e.exit_code)
    except click.exceptions.Abort:
        click.echo("agiletrack: aborted", err=True)
        sys.exit(EXIT_ABORTED)
    except click.ClickException as e:
        _bad_input(e.format_message())
    except (AgiletrackError, OSError) as e:
        _bad_input(user_message(e))
    except Exception:  # noqa: BLE001 - a bug: shown in full, then the report line
        traceback.print_exc()
        click.echo(BUG_REPORT, err=True)
        sys.exit(EXIT_BUG)
    kernels, seconds = compiling.compiled()
    if kernels and notes:
        _note(f"compiled {kernels} kernels in {seconds:.1f} s; later runs load them from "
              "the cache")
    sys.exit(rv if isinstance(rv, int) else 0)


__all__ = ["cli", "main"]
