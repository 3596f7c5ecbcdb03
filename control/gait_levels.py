"""The robot's discrete gaits: one quantiser from a continuous (forward, turn) request to what is walked.

RHex walks at a few discrete forward speeds (gait levels; level 0 = stand, negative levels walk backwards at
the negated speeds) and turns at any rate up to a limit. Both the supervisor (which records what it actually
commanded, for latency compensation) and the gait driver (which puts it on the bus) quantise with
:func:`quantise`, so the two can never disagree about a command.

Two policies differ only in what a small non-zero forward request becomes:

* ``never_stand=False`` (the driver, any client): the nearest level, ties to the slower — 0.04 m/s stands.
* ``never_stand=True`` (the supervisor): at least level 1. The controller shrinks u₁ when the turn rate
  saturates (``control.hybrid.discrete_speed_scaling``); rounding that to a standstill would leave the robot
  turning on the spot with a chattering turn rate instead of closing the last centimetres.

The turn rate is clamped to ±``max_turn_radps`` and rounded to the wire's resolution (1 mrad/s), so that
"unchanged" means unchanged on the wire.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

from control.errors import ControlError

TURN_DECIMALS = 3
"""The turn rate's resolution on the wire (the DBC's GAIT_CMD scale, 1 mrad/s), as decimals of rad/s."""


@dataclass(frozen=True)
class GaitLevels:
    """The discrete gaits: ``speeds_mps[0] == 0`` (stand), then strictly increasing speeds (m/s)."""

    speeds_mps: tuple[float, ...]
    max_turn_radps: float
    allow_reverse: bool = True

    def __post_init__(self) -> None:
        s = tuple(float(v) for v in self.speeds_mps)
        object.__setattr__(self, "speeds_mps", s)
        if not s or s[0] != 0.0 or any(b <= a for a, b in itertools.pairwise(s)):
            raise ControlError(f"GaitLevels: speeds_mps must start at 0 and increase strictly, got {list(s)}")
        if not all(math.isfinite(v) for v in s):
            raise ControlError(f"GaitLevels: speeds_mps must be finite, got {list(s)}")
        if not (math.isfinite(self.max_turn_radps) and self.max_turn_radps > 0):
            raise ControlError(f"GaitLevels: max_turn_radps must be > 0, got {self.max_turn_radps}")

    @classmethod
    def from_speeds(cls, speeds_mps: Sequence[float], max_turn_radps: float, allow_reverse: bool) -> GaitLevels:
        return cls(tuple(speeds_mps), float(max_turn_radps), bool(allow_reverse))


@dataclass(frozen=True)
class Quantised:
    """A request as it will be walked: a signed gait level, its speed, the clamped turn rate."""

    speed_level: int  # signed index into speeds_mps (negative = backwards), 0 = stand
    forward_mps: float
    turn_radps: float
    clamped: tuple[str, ...] = ()  # 'forward_mps' / 'turn_radps' when the request was outside the limits

    @property
    def moving(self) -> bool:
        return self.speed_level != 0 or self.turn_radps != 0.0


def quantise(forward_mps: float, turn_radps: float, levels: GaitLevels, *, never_stand: bool = False) -> Quantised:
    """Snap ``forward_mps`` to a gait level and clamp ``turn_radps`` (pure; see the module docstring).

    Non-finite values stand / do not turn. A backwards request stands (and is reported clamped) unless
    ``allow_reverse``.
    """
    speeds = levels.speeds_mps
    clamped: list[str] = []
    fwd = forward_mps if math.isfinite(forward_mps) else 0.0
    sign = -1 if fwd < 0 else 1
    magnitude = abs(fwd)
    if sign < 0 and not levels.allow_reverse:
        clamped.append("forward_mps")
        magnitude, sign = 0.0, 1
    if magnitude > speeds[-1]:
        clamped.append("forward_mps")
    level = min(range(len(speeds)), key=lambda i: (abs(speeds[i] - magnitude), i))  # ties → the slower
    if never_stand and magnitude > 0 and level == 0 and len(speeds) > 1:
        level = 1
    turn = turn_radps if math.isfinite(turn_radps) else 0.0
    if abs(turn) > levels.max_turn_radps:
        clamped.append("turn_radps")
        turn = math.copysign(levels.max_turn_radps, turn)
    turn = round(turn, TURN_DECIMALS)
    if turn == 0.0:
        turn = 0.0  # drop −0.0
    forward = sign * speeds[level] if level else 0.0
    return Quantised(sign * level, float(forward), float(turn), tuple(clamped))
