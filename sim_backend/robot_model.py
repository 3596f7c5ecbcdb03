"""The simulated RHex's body: a unicycle driven by gait speeds, with the disturbances of a legged robot.

Kinematics (eq. 11, docs/paper-corrections.md): the robot moves along its body +y axis,

    ẋ = −sin θ · u₁,   ẏ = cos θ · u₁,   θ̇ = u₂,

where u₁ (m/s) and u₂ (rad/s) are the speeds the legs actually achieve:

* **first-order response**: the gait speed follows the commanded speed with time constants
  ``speed_time_constant_s`` / ``turn_time_constant_s`` (a gait change takes a few strides);
* **slip** (zero when standing): u₁ = v·(1 − s) with s an Ornstein–Uhlenbeck (OU) slip fraction (mean
  ``slip_mean``, std ``slip_std``), plus a sideways velocity v·l along body +x (OU, std ``lateral_slip_std``);
* **heading noise**: u₂ = ω·(1 + k) + |v|·h, with k an OU turn-rate error (std ``turn_error_std``) and h an
  OU heading drift per metre walked (std ``heading_drift_std_radpm``);
* **pitch and roll from the gait**: the stride phase φ advances at 2π·(|v| + half_track·|ω|)/stride_length;
  pitch = A_p·a·sin 2φ (two tripod stances per stride), roll = A_r·a·sin φ, with activity
  a = min(1, (|v| + half_track·|ω|)/activity_speed_mps).

All OU processes share the correlation time ``slip_correlation_s`` and are discretised exactly, so their
statistics do not depend on the step size. Random draws happen on every step (standing or not), so a run
is a deterministic function of the seed, the initial pose and the sequence of (dt, command).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from control.checks import check_numbers


class RobotModelError(ValueError):
    """An invalid model parameter, step size or command; the message names the field."""


@dataclass(frozen=True)
class RobotModelConfig:
    """Parameters of the simulated body (times in s, speeds in m/s, angles in rad, lengths in m)."""

    speed_time_constant_s: float = 0.15  # first-order response of the forward speed to the command
    turn_time_constant_s: float = 0.10  # ... of the yaw rate
    slip_mean: float = 0.03  # s: share of the forward speed lost to slip (mean) ...
    slip_std: float = 0.03  # ... and its std
    lateral_slip_std: float = 0.02  # l: sideways speed per unit forward speed (std)
    turn_error_std: float = 0.05  # k: relative error of the yaw rate (std)
    heading_drift_std_radpm: float = 0.03  # h: heading drift per metre walked (std)
    slip_correlation_s: float = 0.5  # correlation time of every OU process (s, l, k, h)
    stride_length_m: float = 0.2  # the stride phase advances 2π per this much leg travel
    half_track_m: float = 0.2  # yaw's share of leg travel: |v| + half_track·|ω|
    activity_speed_mps: float = 0.2  # leg travel speed at which pitch and roll reach their amplitudes
    pitch_amplitude_rad: float = 0.03  # A_p
    roll_amplitude_rad: float = 0.02  # A_r

    def __post_init__(self) -> None:
        positive = ("speed_time_constant_s", "turn_time_constant_s", "slip_correlation_s", "stride_length_m",
                    "activity_speed_mps")  # fmt: skip
        rest = [f.name for f in fields(self) if f.name not in positive]
        check_numbers(self, nonnegative=rest, positive=positive, error=RobotModelError)
        if self.slip_mean >= 1:
            raise RobotModelError(f"RobotModelConfig.slip_mean must be < 1, got {self.slip_mean!r}")

    @classmethod
    def noiseless(cls) -> RobotModelConfig:
        """The same body without slip and heading noise (pitch and roll stay)."""
        return cls(slip_mean=0.0, slip_std=0.0, lateral_slip_std=0.0, turn_error_std=0.0, heading_drift_std_radpm=0.0)


@dataclass(frozen=True)
class RobotCommand:
    """What the motor stack asks the legs for: forward gait speed (m/s, body +y) and yaw rate (rad/s)."""

    forward_mps: float = 0.0
    turn_radps: float = 0.0


@dataclass(frozen=True)
class RobotState:
    """The true state. Pose in the world frame; forward/turn are the legs' gait speeds (what the motor
    stack measures, before slip); pitch (nose up positive) and roll (right side down positive) in rad."""

    t_s: float
    x_m: float
    y_m: float
    theta_rad: float
    forward_mps: float
    turn_radps: float
    pitch_rad: float
    roll_rad: float
    gait_phase_rad: float


def wrap_angle(a: float) -> float:
    """Wrap to (−π, π]."""
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


def integrate_unicycle(
    x: float, y: float, theta: float, forward_mps: float, turn_radps: float, dt_s: float
) -> tuple[float, float, float]:
    """Exact integral of eq. 11 for constant (u₁, u₂) over dt: an arc (or a segment when u₂ = 0)."""
    dtheta = turn_radps * dt_s
    if abs(dtheta) < 1e-9:
        mid = theta + 0.5 * dtheta
        return x - math.sin(mid) * forward_mps * dt_s, y + math.cos(mid) * forward_mps * dt_s, theta + dtheta
    r = forward_mps / turn_radps
    return (
        x + r * (math.cos(theta + dtheta) - math.cos(theta)),
        y + r * (math.sin(theta + dtheta) - math.sin(theta)),
        theta + dtheta,
    )


class RobotModel:
    """A pure, deterministic (for a seed) simulated body: ``step(dt, command) -> RobotState``."""

    def __init__(
        self,
        config: RobotModelConfig | None = None,
        initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        seed: int = 0,
    ) -> None:
        self.config = config or RobotModelConfig()
        x, y, theta = (float(v) for v in initial_pose)
        if not all(math.isfinite(v) for v in (x, y, theta)):
            raise RobotModelError(f"initial_pose must be finite, got {initial_pose!r}")
        self._rng = np.random.Generator(np.random.PCG64(seed))
        c = self.config
        # OU states: slip fraction s, lateral slip l, turn error k, heading drift h (start at their means).
        self._ou_mean = np.array([c.slip_mean, 0.0, 0.0, 0.0])
        self._ou_std = np.array([c.slip_std, c.lateral_slip_std, c.turn_error_std, c.heading_drift_std_radpm])
        self._ou = self._ou_mean.copy()
        self._state = RobotState(0.0, x, y, wrap_angle(theta), 0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def state(self) -> RobotState:
        return self._state

    def step(self, dt_s: float, command: RobotCommand) -> RobotState:
        """Advance by ``dt_s`` seconds under ``command``; returns the new state."""
        if not (isinstance(dt_s, int | float) and math.isfinite(dt_s) and dt_s > 0):
            raise RobotModelError(f"step dt_s must be a positive finite number, got {dt_s!r}")
        if not (math.isfinite(command.forward_mps) and math.isfinite(command.turn_radps)):
            raise RobotModelError(f"step command must be finite, got {command!r}")
        c, s = self.config, self._state
        a_v = 1.0 - math.exp(-dt_s / c.speed_time_constant_s)
        a_w = 1.0 - math.exp(-dt_s / c.turn_time_constant_s)
        v_start, w_start = s.forward_mps, s.turn_radps
        v = v_start + (command.forward_mps - v_start) * a_v
        w = w_start + (command.turn_radps - w_start) * a_w
        v_mid, w_mid = 0.5 * (v_start + v), 0.5 * (w_start + w)

        rho = math.exp(-dt_s / c.slip_correlation_s)
        noise = self._rng.standard_normal(4)
        self._ou = self._ou_mean + (self._ou - self._ou_mean) * rho + self._ou_std * math.sqrt(1 - rho * rho) * noise
        slip, lateral, turn_error, drift = (float(v_) for v_ in self._ou)

        u1 = v_mid * (1.0 - slip) if v_mid else 0.0
        u2 = w_mid * (1.0 + turn_error) + abs(v_mid) * drift
        x, y, theta = integrate_unicycle(s.x_m, s.y_m, s.theta_rad, u1, u2, dt_s)
        side = v_mid * lateral * dt_s  # sideways slip along body +x = (cos θ, sin θ) in the world
        mid_theta = 0.5 * (s.theta_rad + theta)
        x += math.cos(mid_theta) * side
        y += math.sin(mid_theta) * side

        leg_speed = abs(v_mid) + c.half_track_m * abs(w_mid)
        phase = math.fmod(s.gait_phase_rad + 2.0 * math.pi * leg_speed / c.stride_length_m * dt_s, 2.0 * math.pi)
        activity = min(1.0, (abs(v) + c.half_track_m * abs(w)) / c.activity_speed_mps)
        pitch = c.pitch_amplitude_rad * activity * math.sin(2.0 * phase)
        roll = c.roll_amplitude_rad * activity * math.sin(phase)
        self._state = RobotState(s.t_s + dt_s, x, y, wrap_angle(theta), v, w, pitch, roll, phase)
        return self._state
