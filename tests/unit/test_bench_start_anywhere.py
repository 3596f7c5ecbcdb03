"""``rhex-servo bench start-anywhere``'s report: the graph's runs read with the campaign's reference path."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench import start_anywhere as sa
from runtime.config import load_config
from runtime.stack_campaign import shortest_paths


def row(start: list[float], result: str, path_m: float | None) -> dict[str, object]:
    outcome = {"duration_s": 30.0, "search_s": 0.0, "tried": [], "final_position_error_m": 0.004,
               "final_heading_error_rad": 0.005, "path_length_m": path_m, "visibility_lost": False,
               "emergencies": 1, "modes": {"track": 30.0}}  # fmt: skip
    return {"start": start, "exit_code": 0 if result == "reached" else 4, "result": result, "wall_s": 40.0,
            "outcome": outcome, "errors": []}  # fmt: skip


def test_each_run_gets_the_campaigns_shortest_path_and_its_ratio() -> None:
    rows = [row([0.3, -2.8, 0.0], "reached", 2.0), row([0.3, -2.8, 0.0], "not_reached", 9.0),
            row([0.0, -6.0, 0.0], "reached", 5.0)]  # fmt: skip  (the last: beyond the range barrier, outside Q)
    sa.add_shortest(rows)
    best = shortest_paths(load_config(None), [(0.3, -2.8, 0.0)])[0]
    assert best is not None and rows[0]["shortest_planar_m"] == best
    assert rows[0]["path_over_shortest"] == pytest.approx(2.0 / best, abs=1e-4)
    assert rows[1]["path_over_shortest"] is None  # not reached: no ratio
    assert rows[2]["shortest_planar_m"] is None and rows[2]["path_over_shortest"] is None
    summary = sa.summarise(rows)
    assert summary["path_over_shortest"]["n"] == 1 and summary["runs_with_emergency_stop"] == 3


def test_report_only_rewrites_the_outputs_from_the_runs_with_their_own_command(tmp_path: Path) -> None:
    (tmp_path / "runs.jsonl").write_text(json.dumps(row([0.3, -2.8, 0.0], "reached", 2.0)) + "\n")
    command = f"rhex-servo bench start-anywhere --region uniform-q --seed 1 --runs 1 --out {tmp_path}"
    (tmp_path / "summary.json").write_text(json.dumps({"command": command, "machine": "the runs' machine"}))
    assert sa.main(["--out", str(tmp_path), "--report-only"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["command"] == command and summary["machine"] == "the runs' machine"
    report = (tmp_path / "report.md").read_text()
    assert "(uniform-q, seed 1)" in report and "path / shortest visible: mean" in report
    with pytest.raises(SystemExit):
        sa.main(["--out", str(tmp_path / "nothing"), "--report-only"])
