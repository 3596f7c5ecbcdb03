"""bench.compare_campaigns: paired by start; agreement within two standard errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench.compare_campaigns import main


def write(directory: Path, errors_m: list[float], reached: list[bool]) -> Path:
    directory.mkdir()
    rows = [{"start": [0.1 * i, -2.0, 0.0], "result": "reached" if ok else "not_reached",
             "outcome": {"final_position_error_m": e, "final_heading_error_rad": 0.004, "duration_s": 50.0 + i,
                         "path_length_m": 3.0 + 0.1 * i}, "path_over_shortest": 1.3 + 0.01 * i}
            for i, (e, ok) in enumerate(zip(errors_m, reached, strict=True))]  # fmt: skip
    (directory / "runs.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return directory


def test_the_same_figures_agree_and_a_shift_does_not(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = [0.008, 0.009, 0.007, 0.010, 0.008, 0.009]
    a = write(tmp_path / "a", base, [True] * 6)
    b = write(tmp_path / "b", [e + 0.0001 * (-1) ** i for i, e in enumerate(base)], [True] * 5 + [False])
    c = write(tmp_path / "c", [e + 0.01 for e in base], [True] * 6)
    assert main([str(a), str(b), "--out", str(tmp_path / "ab.md")]) == 0
    ab = capsys.readouterr().out
    assert "a **6 / 6**, b **5 / 6**; both: 5" in ab
    row = ab.split("| final position error (cm) |")[1].split("\n")[0]
    assert row.endswith("yes |")
    assert (tmp_path / "ab.md").read_text() == ab
    main([str(a), str(c)])
    ac = capsys.readouterr().out
    assert ac.split("final position error")[1].split("\n")[0].endswith("no |")  # 1 cm worse on every run


def test_campaigns_without_a_shared_start_are_refused(tmp_path: Path) -> None:
    a = write(tmp_path / "a", [0.01, 0.01], [True, True])
    other = tmp_path / "b"
    other.mkdir()
    (other / "runs.jsonl").write_text(json.dumps({"start": [9, 9, 9], "result": "reached", "outcome": {}}) + "\n")
    with pytest.raises(SystemExit, match="share no start pose"):
        main([str(a), str(other)])
