"""Printed tables: laid out in 80 columns, piped or not, nothing cut."""

import io

from rich.console import Console

from agiletrack.cli.output import TABLE_WIDTH, print_table


def _printed(rows):
    buf = io.StringIO()
    print_table("a title", rows, out=Console(file=buf, width=TABLE_WIDTH))
    return buf.getvalue()


def test_a_wide_table_fits_80_columns_and_keeps_every_cell():
    header = ["RMS (mean over runs)"] + [f"tracker-{i} (ours)" for i in range(12)]
    rows = [header] + [[f"|P_{a} - {a}| [cm]"] + [f"{i + 0.25 * k:.2f}" for i in range(12)]
                       for k, a in enumerate("xyz")]
    text = _printed(rows)
    assert max(len(line) for line in text.splitlines()) <= TABLE_WIDTH
    for row in rows:
        for cell in row:
            assert cell in text  # whole: transposed and grouped, never folded or cut
    assert "tracker-11 (ours)" in text and "…" not in text


def test_a_narrow_table_is_printed_as_given():
    rows = [["limit", "value", "unit"], ["weight", "0.3335", "N"]]
    text = _printed(rows)
    assert text.index("limit") < text.index("value") < text.index("unit")
    assert "(1/" not in text
