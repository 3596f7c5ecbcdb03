"""Start poses nobody picked: reproducible draws, and the graph's ``uniform-q`` starts are the campaign's."""

from __future__ import annotations

import pytest

from bench.start_anywhere import inside_q
from runtime.config import load_config
from runtime.stack_campaign import StackSpec, plan_starts
from sim_backend.starts import draw_starts

GOAL = (0.0, -1.6, 0.0)


def test_the_first_n_starts_of_a_seed_do_not_depend_on_how_many_are_asked() -> None:
    for region in ("box", "disc"):
        assert draw_starts(5, 7, region, GOAL) == draw_starts(12, 7, region, GOAL)[:5]
        assert draw_starts(5, 7, region, GOAL) != draw_starts(5, 8, region, GOAL)


def test_the_graph_benchs_uniform_q_starts_are_the_stack_campaigns() -> None:
    """So that `bench start-anywhere --region uniform-q --seed 1` pairs by start with `campaign stack --seed 1`."""
    q = inside_q("uniform-q")
    assert q is not None and inside_q("box") is None
    graph = draw_starts(6, 1, "uniform-q", GOAL, 0.3, q)
    assert graph == plan_starts(StackSpec(runs=6, seed=1), load_config(None))
    assert all(q(s) for s in graph)


def test_uniform_q_needs_the_predicate_and_an_unknown_region_is_named() -> None:
    with pytest.raises(ValueError, match="inside_q"):
        draw_starts(1, 1, "uniform-q", GOAL)
    with pytest.raises(ValueError, match="region must be one of"):
        draw_starts(1, 1, "square", GOAL)
