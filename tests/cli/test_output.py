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
