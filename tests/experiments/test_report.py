"""The comparison report (docs/spec.md §7): every file written and parseable."""

import csv
import json

import pytest
from markdown_tables import rendered_tables

from agiletrack.control import CONTROLLERS
from agiletrack.experiments.report import TABLE_ROWS, THESIS_RMS, markdown_table, run_comparison


def test_compare_n5_writes_every_file_of_the_report(tmp_path):
    names = sorted(CONTROLLERS)
    doc = run_comparison(names, n=5, seed=0, out=tmp_path)
    files = {p.name for p in tmp_path.iterdir()}
    assert files == {"summary.md", "summary.csv", "metrics.json", "tracking.png",
                     "rms_distribution.png"}
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert set(metrics["controllers"]) == set(names)
    for name in names:
        c = metrics["controllers"][name]
        assert c["n_runs"] == 5 and len(c["runs"]) == 5
        assert [r["seed"] for r in c["runs"]] == [0, 1, 2, 3, 4]
        assert c["rms"]["x_cm"] == pytest.approx(
            sum(r["rms"]["x_cm"] for r in c["runs"]) / 5, rel=1e-12)
        assert c == doc["controllers"][name]
    rows = list(csv.DictReader((tmp_path / "summary.csv").open()))
    assert [r["controller"] for r in rows] == names
    assert float(rows[0]["rms_x_cm_mean"]) == pytest.approx(
        metrics["controllers"][names[0]]["rms"]["x_cm"], abs=1e-4)
    md = (tmp_path / "summary.md").read_text()
    [table] = rendered_tables(md)  # as a reader sees it: every row as wide as the header
    header, body = table[0], table[1:]
    assert header[1:] == ([f"{n} (ours)" for n in names]
                          + [f"{t} (thesis)" for t in THESIS_RMS])
    assert all(len(row) == len(header) for row in body)
    labels = [row[0] for row in body]
    for key, label in TABLE_ROWS:  # |P_x - x| and the like, whole, in the first column
        row = body[labels.index(label)]
        for j, name in enumerate(names, start=1):
            assert float(row[j]) == pytest.approx(metrics["controllers"][name]["rms"][key],
                                                  abs=0.006)
    for png in ("tracking.png", "rms_distribution.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_markdown_cells_keep_bars_and_backslashes():
    rows = [["a | b", "c\\d"], ["|P_x - x| [cm]", "1.5\nnext"]]
    assert rendered_tables(markdown_table(rows)) == [[["a | b", "c\\d"],
                                                     ["|P_x - x| [cm]", "1.5 next"]]]


def test_compare_refuses_bad_n_and_names(tmp_path):
    with pytest.raises(ValueError, match=r"run_comparison\.n:"):
        run_comparison(["pid"], n=0)
    with pytest.raises(ValueError, match="unknown controller"):
        run_comparison(["pid", "nope"], n=2, out=tmp_path)
    with pytest.raises(ValueError, match="no controller"):
        run_comparison([], n=2, out=tmp_path)
    assert not any(tmp_path.iterdir())  # nothing written


def test_duplicate_controller_names_run_once():
    doc = run_comparison(["pid", "pid"], n=1)
    assert list(doc["controllers"]) == ["pid"]
