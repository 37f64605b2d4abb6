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


TABLE_WIDTH = 80  # columns a printed table is laid out in, piped or in a terminal


def _table(title, rows):
    from rich.table import Table
    from rich.text import Text
    t = Table(title=Text(str(title)))
    # the row labels' column keeps its words whole (up to 24 characters)
    label_width = min(24, max(len(w) for r in rows for w in str(r[0]).split() or [""]))
    for i, h in enumerate(rows[0]):
        # fold: a cell too wide for its column wraps; nothing is cut to an ellipsis
        t.add_column(Text(str(h)), justify="left" if i == 0 else "right", overflow="fold",
                     min_width=label_width if i == 0 else None)
    for r in rows[1:]:
        t.add_row(*[Text(str(c)) for c in r])
    return t


def print_table(title, rows, out=None) -> None:
    """``rows[0]`` the header, first column left-aligned, the others right-aligned.
    Every string is plain text: a unit such as ``[cm]`` is printed, not read as markup.

    Laid out in :data:`TABLE_WIDTH` columns whether or not the output is a terminal (the
    same text either way).  A table wider than that with more columns than rows is
    transposed (``compare``'s trackers as rows); cells wrap rather than being cut, and
    what still does not fit is printed as several tables, the first column repeated."""
    from rich.console import Console
    out = out or Console(width=TABLE_WIDTH)

    def fits(rs):  # the widths rich lays the table out in, its borders and padding
        widths = _table(title, rs)._calculate_column_widths(out, out.options)
        return sum(widths) + 3 * len(widths) + 1 <= out.width

    if len(rows[0]) > len(rows) and not fits(rows):
        rows = [list(col) for col in zip(*rows, strict=True)]
    # columns 1.. in groups that fit beside the label column
    groups, start = [], 1
    while start < len(rows[0]):
        stop = start + 1
        while stop < len(rows[0]) and fits([[r[0], *r[start:stop + 1]] for r in rows]):
            stop += 1
        groups.append((start, stop))
        start = stop
    for k, (a, b) in enumerate(groups or [(1, 1)]):
        part = f" ({k + 1}/{len(groups)})" if len(groups) > 1 else ""
        out.print(_table(f"{title}{part}", [[r[0], *r[a:b]] for r in rows]))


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
