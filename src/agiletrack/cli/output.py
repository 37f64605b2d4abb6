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


def output_problem(path, *, folder: bool = False) -> str | None:
    """Why an output ``path`` (a file, or with ``folder`` a folder) cannot be written, or
    ``None``.  A file is probed in the nearest folder that exists (and removed), so a
    read-only or virtual file system fails here, before any work, not after it."""
    import os
    import tempfile
    from pathlib import Path
    p = Path(path)
    if not folder and p.is_dir():
        return f"{path}: is a folder, expected a file"
    if folder and p.exists() and not p.is_dir():
        return f"{path}: is a file, expected a folder"
    here = p if folder else p.parent
    while not here.exists() and here != here.parent:
        here = here.parent
    if not here.is_dir():
        return f"{path}: {here} is not a folder"
    try:
        fd, probe = tempfile.mkstemp(prefix=".agiletrack-probe-", dir=here)
    except OSError as exc:
        return f"{path}: cannot write in {here} ({exc.strerror or exc})"
    os.close(fd)
    os.unlink(probe)
    return None


class OutputPath(click.Path):
    """An output file (or ``folder=True`` folder) option, checked writable when the
    command line is parsed: before any work starts."""

    def __init__(self, *, folder: bool = False):
        super().__init__(file_okay=not folder, dir_okay=folder)
        self.folder = folder

    def convert(self, value, param, ctx):
        value = super().convert(value, param, ctx)
        problem = output_problem(value, folder=self.folder)
        if problem is not None:
            self.fail(problem, param, ctx)
        return value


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

    def fits(rs):  # the widths rich lays the table out in (padding included), its borders
        widths = _table(title, rs)._calculate_column_widths(out, out.options)
        return sum(widths) + len(widths) + 1 <= out.width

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


PROGRESS_LINE_S = 15.0  # seconds between a task's progress lines off a terminal


def runs_bar(bars, description: str):
    """One bar over a sharded job on ``bars`` (a :class:`LazyProgress` made with
    :data:`RUN_COLUMNS`): the ``progress(done_runs, total_runs)`` callback that drives it."""
    task = []

    def progress(done, total):
        if not task:
            task.append(bars.bar.add_task(description, total=total))
        bars.bar.update(task[0], completed=done)
    return progress


def resume_note(cluster: dict) -> str:
    """The line a resumed job prints on stderr: how many shards it kept and ran."""
    return (f"agiletrack: resumed: {cluster['reused']} of {cluster['shards']} shards kept from "
            f"the report folder, {cluster['ran']} run")


def run_columns(unit: str = "runs"):
    """The columns of a sharded job's bar: done / total ``unit``, per second, ETA."""
    from rich.progress import BarColumn, ProgressColumn, TextColumn, TimeRemainingColumn
    from rich.text import Text

    class Rate(ProgressColumn):
        def render(self, task):
            return Text("" if task.speed is None else f"{task.speed:,.1f} {unit}/s")

    return (TextColumn("{task.description}"), BarColumn(),
            TextColumn(f"{{task.completed:,.0f}}/{{task.total:,.0f}} {unit}"), Rate(),
            TimeRemainingColumn())


def _clock(seconds) -> str:
    s = int(seconds)
    if s >= 3600:
        return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"
    return f"{s // 60}:{s % 60:02d}"


def _progress_line(progress, task_id) -> None:
    """One line for task ``task_id`` of ``progress`` where one is due (see LazyProgress)."""
    import time
    task = progress._tasks[task_id]
    now = time.monotonic()
    last = task.fields.get("_line_at")
    done = task.total is not None and task.completed >= task.total
    if done and task.fields.get("_line_done"):
        return
    if last is None:  # the first update starts the clock; no line yet
        task.fields["_line_at"] = now
        if not done:
            return
    elif not done and now - last < PROGRESS_LINE_S:
        return
    task.fields["_line_at"] = now
    task.fields["_line_done"] = done
    parts = [str(task.description)]
    if task.total:
        parts.append(f"{100 * task.completed / task.total:.0f} % "
                     f"({task.completed:,.0f}/{task.total:,.0f})")
    else:
        parts.append(f"{task.completed:,.0f}")
    text = f"{parts[0]}: {parts[1]}, {_clock(task.elapsed or 0.0)} elapsed"
    if not done and task.time_remaining is not None:
        text += f", about {_clock(task.time_remaining)} left"
    progress.console.print(text, markup=False, highlight=False, soft_wrap=True)


class LazyProgress:
    """A rich progress bar (``rich.progress.Progress(*columns, **options)``) that
    starts at its first use (:attr:`bar`), so that an error raised before any work
    starts is the one line on stderr, with no bar before it.

    Where its console is not a terminal (output redirected to a file, a CI log) a bar
    draws nothing, and a long run would look hung: there it prints a plain line per
    task every :data:`PROGRESS_LINE_S` seconds and when the task completes
    (``description: 45 % (1,200/2,700), 2:01 elapsed, about 2:30 left``)."""

    def __init__(self, *columns, **options):
        self._columns = columns
        self._options = options
        self._bar = None
        self._lines = False  # LineProgress: periodic lines, the console not a terminal

    @property
    def bar(self):
        if self._bar is None:
            from rich.progress import Progress

            class LineProgress(Progress):
                """Progress that also prints periodic lines off a terminal."""

                def update(self, task_id, **fields):
                    super().update(task_id, **fields)
                    _progress_line(self, task_id)

            console = self._options.get("console")
            self._lines = console is not None and not console.is_terminal
            self._bar = (LineProgress if self._lines else Progress)(*self._columns,
                                                                   **self._options)
            self._bar.start()
        return self._bar

    def __enter__(self) -> LazyProgress:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if self._bar is not None:
            if exc_type is None and self._lines:
                for task in self._bar.tasks:  # the last line of a task that ran past its clock
                    if "_line_at" in task.fields and not task.fields.get("_line_done"):
                        self._bar.console.print(
                            f"{task.description}: done, {_clock(task.elapsed or 0.0)} elapsed",
                            markup=False, highlight=False, soft_wrap=True)
            self._bar.stop()
