"""The one gait quantiser (control.gait_levels): levels, ties, the two policies, clamps, and that what the
supervisor commands passes through the driver unchanged."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.errors import ControlError
from control.gait_levels import GaitLevels, quantise
from control.supervisor import Decision, State
from control.supervisor_core import gait_command_fields
from drivers.gait_driver import GaitDriverConfig, quantise_command

LEVELS = GaitLevels((0.0, 0.1, 0.2, 0.3), max_turn_radps=1.0, allow_reverse=True)


@pytest.mark.parametrize(
    ("forward", "level", "mps"),
    [(0.0, 0, 0.0), (0.04, 0, 0.0), (0.05, 0, 0.0), (0.051, 1, 0.1), (0.17, 2, 0.2), (0.9, 3, 0.3), (-0.26, -3, -0.3)],
)
def test_nearest_level_ties_to_the_slower(forward: float, level: int, mps: float) -> None:
    q = quantise(forward, 0.0, LEVELS)
    assert (q.speed_level, q.forward_mps) == (level, mps)


def test_never_stand_keeps_a_small_request_walking() -> None:
    assert quantise(0.02, 0.0, LEVELS, never_stand=True).speed_level == 1
    assert quantise(-0.02, 0.0, LEVELS, never_stand=True).speed_level == -1
    assert quantise(0.0, 0.0, LEVELS, never_stand=True).speed_level == 0


def test_clamps_are_reported_and_reverse_can_be_refused() -> None:
    q = quantise(2.0, -5.0, LEVELS)
    assert (q.forward_mps, q.turn_radps, q.clamped) == (0.3, -1.0, ("forward_mps", "turn_radps"))
    no_reverse = GaitLevels(LEVELS.speeds_mps, 1.0, allow_reverse=False)
    q = quantise(-0.2, 0.3, no_reverse, never_stand=True)
    assert (q.speed_level, q.forward_mps, q.turn_radps, q.clamped) == (0, 0.0, 0.3, ("forward_mps",))


def test_non_finite_requests_neither_walk_nor_turn_and_turn_has_wire_resolution() -> None:
    q = quantise(math.nan, math.inf, LEVELS)
    assert (q.speed_level, q.turn_radps, q.moving) == (0, 0.0, False)
    assert quantise(0.0, 0.40004, LEVELS).turn_radps == 0.4
    assert math.copysign(1.0, quantise(0.0, -0.0001, LEVELS).turn_radps) == 1.0  # no −0.0 on the wire


def test_bad_levels_are_refused() -> None:
    for speeds in ((), (0.1, 0.2), (0.0, 0.2, 0.2), (0.0, math.inf)):
        with pytest.raises(ControlError):
            GaitLevels(speeds, 1.0)
    with pytest.raises(ControlError):
        GaitLevels((0.0, 0.1), 0.0)


def test_the_supervisors_commands_pass_through_the_driver_unchanged() -> None:
    """One quantiser: whatever the supervisor sends is already a gait the driver walks as it is."""
    driver = GaitDriverConfig(gait_speeds_mps=LEVELS.speeds_mps, max_turn_radps=1.0, allow_reverse=True)
    rng = np.random.default_rng(3)
    for forward, turn in rng.uniform(-0.5, 0.5, size=(500, 2)) * (1.0, 3.0):
        fields = gait_command_fields(Decision(State.F1, False, float(forward), float(turn), ""), LEVELS, None)
        q = quantise_command(fields["forward_mps"], fields["turn_radps"], driver)
        assert (q.speed_level, q.forward_mps, q.turn_radps) == (
            fields["speed_level"],
            fields["forward_mps"],
            fields["turn_radps"],
        )
