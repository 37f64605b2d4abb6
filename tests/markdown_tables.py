"""Markdown tables as a reader sees them: rendered by Python-Markdown, cells read back."""

from html.parser import HTMLParser

import markdown


class _Cells(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tables, self._row, self._cell = [], None, None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self._row = []
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self._row.append("".join(self._cell).strip())
            self._cell = None
        elif tag == "tr":
            self.tables[-1].append(self._row)

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def rendered_tables(text: str) -> list[list[list[str]]]:
    """Every table of the Markdown ``text``, rendered, as rows of cell texts (header first)."""
    parser = _Cells()
    parser.feed(markdown.markdown(text, extensions=["tables"]))
    return parser.tables
