"""Atomic output (agiletrack.core._io): report folders written as one run or none, and
the lock that keeps a second run off a folder."""

from __future__ import annotations

import pytest

from agiletrack.core._io import RunLockedError, report_folder, run_lock
from agiletrack.core.errors import ConfigError

NAMES = ("summary.md", "tracking.png")


def _contents(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def test_a_report_replaces_the_old_one_whole(tmp_path):
    rep = tmp_path / "rep"
    with report_folder(rep, NAMES) as tmp:
        (tmp / "summary.md").write_text("old")
        (tmp / "tracking.png").write_bytes(b"old figure")
        assert not rep.exists()  # nothing there until the block succeeds
    assert _contents(rep) == {"summary.md": b"old", "tracking.png": b"old figure"}
    with report_folder(rep, NAMES) as tmp:
        (tmp / "summary.md").write_text("new")  # this run writes no figure
    # one run or none: the old figure does not sit beside the new summary
    assert _contents(rep) == {"summary.md": b"new"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]  # no temporary, no lock


def test_a_failed_or_killed_run_leaves_the_old_report(tmp_path):
    rep = tmp_path / "rep"
    with report_folder(rep, NAMES) as tmp:
        (tmp / "summary.md").write_text("old")

    def killed():
        with report_folder(rep, NAMES) as tmp:
            (tmp / "tracking.png").write_bytes(b"half")
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        killed()
    assert _contents(rep) == {"summary.md": b"old"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]
    # what a SIGKILLed run leaves (its temporary folder) goes at the next run
    (tmp_path / ".rep.tmp-killed").mkdir()
    with report_folder(rep, NAMES) as tmp:
        (tmp / "summary.md").write_text("new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]


def test_a_folder_holding_anything_else_is_never_replaced(tmp_path):
    (tmp_path / "mine.txt").write_text("the user's")
    with pytest.raises(ConfigError, match=r"holds 'mine\.txt', which this report does not "
                                          r"write.*choose a new or empty one"), \
            report_folder(tmp_path, NAMES):
        pytest.fail("no work may start")
    assert (tmp_path / "mine.txt").read_text() == "the user's"
    (tmp_path / "f").write_text("x")
    with pytest.raises(ConfigError, match="exists and is not a folder"), \
            report_folder(tmp_path / "f", NAMES):
        pytest.fail("no work may start")


def test_a_second_run_on_the_folder_fails_at_once(tmp_path):
    rep = tmp_path / "rep"
    with run_lock(rep), \
            pytest.raises(RunLockedError, match=r"rep: in use by another run \(process \d+"), \
            report_folder(tmp_path / "x" / ".." / "rep", NAMES):
        pytest.fail("no work may start")
    with report_folder(rep, NAMES) as tmp:  # free again once released
        (tmp / "summary.md").write_text("ok")
    assert not list(tmp_path.glob(".*"))


def test_a_run_killed_between_its_renames_gets_the_old_report_back(tmp_path):
    """The swap is two renames: killed between them, the old report sits in
    ``.rep.old-*``; the next run puts it back before anything else."""
    rep = tmp_path / "rep"
    old = tmp_path / ".rep.old-killed"
    old.mkdir()
    (old / "rep").mkdir()
    (old / "rep" / "summary.md").write_text("old")
    with pytest.raises(KeyboardInterrupt), report_folder(rep, NAMES):
        raise KeyboardInterrupt  # this run fails too: the old report must survive it
    assert _contents(rep) == {"summary.md": b"old"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]


def test_names_with_glob_characters_touch_only_their_own_leftovers(tmp_path):
    other = tmp_path / ".rep1.tmp-another-run"
    other.mkdir()
    with report_folder(tmp_path / "rep[1]", NAMES) as tmp:
        (tmp / "summary.md").write_text("x")
    assert other.is_dir()  # "[1]" is not a pattern


def test_the_working_folder_is_never_replaced(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for target in (tmp_path, tmp_path.parent):
        with pytest.raises(ConfigError, match="working folder"), report_folder(target, NAMES):
            pytest.fail("no work may start")
