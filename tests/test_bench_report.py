"""docs/benchmarks.md sections: each script rewrites only its own."""

from __future__ import annotations

from pathlib import Path

import pytest

import subprocess

from bench.report import HEADER, _git_commit, provenance, reference_ms, write_section


def test_sections_are_created_replaced_and_kept_apart(tmp_path: Path) -> None:
    md = tmp_path / "docs" / "benchmarks.md"
    write_section(md, "bench.a", "A1")
    assert md.read_text().startswith(HEADER)
    write_section(md, "bench.b", "B1\n")
    write_section(md, "bench.a", "A2 | table")
    text = md.read_text()
    assert "A1" not in text and "<!-- bench.a:start -->\nA2 | table\n<!-- bench.a:end -->" in text
    assert "<!-- bench.b:start -->\nB1\n<!-- bench.b:end -->" in text
    assert text.index("bench.a:start") < text.index("bench.b:start")  # replaced in place
    # Hand-written text outside the markers survives a rewrite.
    md.write_text(text + "\nNotes by hand.\n")
    write_section(md, "bench.b", "B2")
    assert md.read_text().endswith("Notes by hand.\n") and "B1" not in md.read_text()


def test_unbalanced_markers_and_bad_keys_are_refused(tmp_path: Path) -> None:
    md = tmp_path / "benchmarks.md"
    md.write_text(HEADER + "<!-- bench.a:start -->\nhalf a section\n")
    with pytest.raises(ValueError, match="unbalanced"):
        write_section(md, "bench.a", "x")
    with pytest.raises(ValueError, match="section key"):
        write_section(md, "a-->b", "x")


def test_provenance_names_the_command() -> None:
    line = provenance("python -m bench.detect --no-real")
    assert "*Command:* `python -m bench.detect --no-real`" in line and "*Commit:*" in line and "*Machine:*" in line


def test_the_commit_is_marked_dirty_by_code_changes_not_by_the_benchmark_page(tmp_path: Path) -> None:
    def git(*args: str) -> str:
        return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@localhost", *args], cwd=tmp_path,
                              check=True, capture_output=True, text=True).stdout.strip()

    git("init", "-q")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "benchmarks.md").write_text("old tables\n")
    (tmp_path / "code.py").write_text("x = 1\n")
    git("add", ".")
    git("commit", "-q", "-m", "first")
    head = git("rev-parse", "--short", "HEAD")
    assert _git_commit(tmp_path) == head
    (tmp_path / "docs" / "benchmarks.md").write_text("tables an earlier bench of the chain wrote\n")
    (tmp_path / "scratch.py").write_text("untracked\n")
    assert _git_commit(tmp_path) == head
    (tmp_path / "code.py").write_text("x = 2\n")
    assert _git_commit(tmp_path) == f"{head} (with uncommitted changes)"


def test_reference_workload_rejects_no_repeats() -> None:
    """The machine reference is a median over runs: zero runs has none to give."""
    with pytest.raises(ValueError, match="repeats"):
        reference_ms(repeats=0)
