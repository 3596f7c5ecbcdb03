"""runtime.progress: a bar with an ETA on stderr, nothing with --quiet; stdout untouched."""

from __future__ import annotations

import pytest

from runtime.progress import Progress


def test_progress_reports_on_stderr_and_finishes(capsys: pytest.CaptureFixture[str]) -> None:
    with Progress("stack bearings") as progress:
        for i in range(1, 6):
            progress(i, 5)
    out, err = capsys.readouterr()
    assert out == ""
    assert "stack bearings" in err and "5/5" in err


def test_quiet_progress_writes_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    with Progress("stack bearings", quiet=True) as progress:
        for i in range(1, 6):
            progress(i, 5)
    assert capsys.readouterr() == ("", "")


def test_a_bar_left_unfinished_is_closed_on_exit(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(RuntimeError), Progress("table", unit="cell") as progress:
        progress(1, 3)
        raise RuntimeError("interrupted")
    assert "1/3" in capsys.readouterr().err
