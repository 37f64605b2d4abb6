"""How the command line prints: one JSON document (``--json``), rich tables on
stdout, progress bars on stderr."""

from __future__ import annotations

import json

import click


def emit_json(doc) -> None:
    """``doc`` as the one JSON document on stdout (numpy scalars and arrays as numbers)."""
    click.echo(json.dumps(doc, indent=1, default=_json_default))


def _json_default(o):
    import numpy as np
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


def console():
    """A rich console on stderr (progress, notes), leaving stdout to results."""
    from rich.console import Console
    return Console(stderr=True)


def print_table(title, rows, out=None) -> None:
    """``rows[0]`` the header, first column left-aligned, the others right-aligned.
    Every string is plain text: a unit such as ``[cm]`` is printed, not read as markup."""
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text
    out = out or Console()
    t = Table(title=Text(str(title)))
    for i, h in enumerate(rows[0]):
        t.add_column(Text(str(h)), justify="left" if i == 0 else "right")
    for r in rows[1:]:
        t.add_row(*[Text(str(c)) for c in r])
    out.print(t)


class LazyProgress:
    """A rich progress bar (``rich.progress.Progress(*columns, **options)``) that
    starts at its first use (:attr:`bar`), so that an error raised before any work
    starts is the one line on stderr, with no bar before it."""

    def __init__(self, *columns, **options):
        self._columns = columns
        self._options = options
        self._bar = None

    @property
    def bar(self):
        if self._bar is None:
            from rich.progress import Progress
            self._bar = Progress(*self._columns, **self._options)
            self._bar.start()
        return self._bar

    def __enter__(self) -> LazyProgress:
        return self

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.stop()
