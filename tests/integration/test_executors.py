"""A stack campaign gives the same rows on every executor: in this process, a local pool, a local dask cluster
(and Ray when it is installed). Each run's random stream comes from ``SeedSequence.spawn`` by index."""

from __future__ import annotations

import importlib.util
import re
from typing import Any

import pytest

from runtime.executors import ExecutorError, open_executor
from runtime.stack_campaign import StackSpec, run_stack

pytestmark = pytest.mark.integration

SPEC = StackSpec(runs=3, seed=7, level="bearings", starts="uniform-q", duration_s=3.0)


def comparable(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.fixture(scope="module")
def in_process() -> list[dict[str, Any]]:
    rows = run_stack(SPEC, jobs=1, shortest=False)
    assert len(rows) == 3 and all(r["outcome"]["truth_samples"] > 0 for r in rows)
    return comparable(rows)


@pytest.mark.parametrize(("executor", "jobs"), [("local", 2), ("dask-local", 2)])
def test_every_executor_gives_the_rows_of_jobs_1(in_process: list[dict[str, Any]], executor: str, jobs: int) -> None:
    if executor.startswith("dask"):
        pytest.importorskip("distributed")
    assert comparable(run_stack(SPEC, jobs=jobs, shortest=False, executor=executor)) == in_process


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed (rhex-servo[cluster])")
def test_ray_gives_the_rows_of_jobs_1(in_process: list[dict[str, Any]]) -> None:
    assert comparable(run_stack(SPEC, jobs=2, shortest=False, executor="ray")) == in_process


def test_a_bad_executor_is_a_one_line_error() -> None:
    with pytest.raises(ExecutorError, match="expected local, dask-local"), open_executor("spark://x"):
        pass
    with pytest.raises(ExecutorError, match=re.escape("no dask scheduler at tcp://127.0.0.1:9")), open_executor(
        "dask://127.0.0.1:9", connect_timeout_s=1.0
    ):
        pass
