"""Provenance names the code that ran: this checkout's commit, never an enclosing one's."""

from __future__ import annotations

import subprocess
from pathlib import Path

from wsan_nav.tools.provenance import _checkout_commit, commit

ROOT = Path(__file__).resolve().parent.parent


def _git(folder: Path, *argv: str) -> str:
    return subprocess.run(
        ["git", "-C", str(folder), *argv], check=True, capture_output=True, text=True
    ).stdout.strip()


def test_a_checkout_names_its_head(tmp_path):
    _git(tmp_path, "init", "-q")
    (tmp_path / "a.txt").write_text("one\n")
    _git(tmp_path, "add", "a.txt")
    _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "one")
    head = _git(tmp_path, "rev-parse", "HEAD")
    assert _checkout_commit(tmp_path.resolve()) == head
    (tmp_path / "a.txt").write_text("two\n")
    dirty = _checkout_commit(tmp_path.resolve())
    (tmp_path / "a.txt").write_text("three\n")
    assert dirty.startswith(head + "+dirty-")
    assert _checkout_commit(tmp_path.resolve()) not in (head, dirty)  # two dirty trees differ


def test_a_copy_inside_another_repository_names_no_commit(tmp_path):
    # a wheel installed into a venv inside some checkout: that checkout's HEAD is not
    # the code that runs
    _git(tmp_path, "init", "-q")
    installed = tmp_path / ".venv" / "lib" / "site-packages" / "wsan_nav"
    installed.mkdir(parents=True)
    assert _checkout_commit(installed.resolve()) is None
    assert _checkout_commit((tmp_path / "missing").resolve()) is None


def test_this_checkout_is_named():
    assert commit().startswith(_git(ROOT, "rev-parse", "HEAD"))
