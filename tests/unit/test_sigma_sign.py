"""σ₃'s sign (eq. 47) is a limit at the goal: probed closer when the first probes disagree (control.sigma)."""

from __future__ import annotations

import numpy as np
import pytest

from control import goal as goal_planning
from control.sigma import DivergenceSigma, center_direction, destabilising_sign
from runtime.config import load_config
from runtime.processes.supervisor import goal_settings

SETTINGS = goal_settings(load_config(None, ()))
# A goal of the soak (docs/results/soak) that goal planning refused: along W^c, div f₂ has an even part that
# dominates at 10⁻³ from the goal on one side, so the probes there disagreed.
HARD_GOAL = (-1.69, -3.024, -0.364)


def test_a_goal_whose_far_probes_disagree_is_planned_with_the_sign_of_the_near_ones() -> None:
    plan = goal_planning.plan_goal(SETTINGS, pose=HARD_GOAL)
    nav, manifold = plan.nav, plan.sigma.manifold  # type: ignore[attr-defined]
    v0, div = center_direction(nav), DivergenceSigma()

    def sign(h: float) -> float:
        q = (nav.goal + h * v0)[None, :]
        _, grad, _ = nav.evaluate(q)
        return float(np.sign(div(q, grad)[0] * manifold.G(q)[0]))

    assert {sign(1e-3), sign(-1e-3), sign(3e-4), sign(-3e-4)} == {-1.0, 1.0}  # the old probes: inconsistent
    near = {sign(h) for h in (1e-4, -1e-4, 3e-5, -3e-5)}
    assert len(near) == 1
    assert plan.sigma.sign == near.pop()  # type: ignore[attr-defined]


def test_the_default_goal_keeps_its_sign() -> None:
    plan = goal_planning.plan_goal(SETTINGS, pose=(0.0, -1.6, 0.0))
    assert plan.sigma.sign in (-1.0, 1.0)  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="offsets"):

        class Flat:  # a manifold function that is 0 everywhere: no sign at any scale
            def G(self, q: np.ndarray) -> np.ndarray:
                return np.zeros(len(q))

        destabilising_sign(plan.nav, Flat())  # type: ignore[arg-type]
