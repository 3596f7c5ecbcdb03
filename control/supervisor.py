"""The supervisory state machine of §IV-A.4 with the experimental controller of §IV-B, as a pure object.

States and transitions (each transition names its reason in the returned :class:`Decision`):

    IDLE ──goal──► F2 (f̂₂, eq. 61/63)
    F2 ──σ crosses zero (the stable-manifold approximation), confirmed on `flip_confirm` samples──► F1
    F1 ──ξ ≤ γ (center manifold) outside the goal set, after `min_dwell_f1_s`──► F2
    F1, F2 ──φ < ε, or position and heading within tolerance──► SETTLE (stop, so that no turn is still going on)
    SETTLE ──after `settle_dwell_s`, the mean of the poses measured while standing inside the tolerances──► DONE
           (stop; stays there until a new goal)
    SETTLE ──that mean outside them at the end of the dwell, or beyond `settle_exit_scale` × them earlier (the
           robot coasted on)──► F1 (resume the approach)
    F1, F2 ──landmark not visible, or pose outside Q──► EMERGENCY_STOP ──after `emergency_stop_s`──► EMERGENCY_ROTATE
    EMERGENCY_* ──landmark visible again with the pose inside Q──► F2 (restart as at the beginning)
    any moving state ──no fresh pose (stale or missing input)──► HOLD (stop) ──fresh pose──► the state it left

Every output is either a finite command or an explicit stop: the object never returns NaN. Times are seconds on
the caller's monotonic clock; the object keeps no clock of its own.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import StrEnum

import numpy as np

from control.camera_map import camera_map
from control.errors import ControlError
from control.fields import escape_input, xi_parts
from control.hybrid import ExperimentalParams, discrete_speed_scaling, regulated_f2_inputs
from control.navigation import NavigationFunction
from control.sigma import Sigma


class State(StrEnum):
    IDLE = "IDLE"
    F2 = "F2"
    F1 = "F1"
    SETTLE = "SETTLE"
    DONE = "DONE"
    HOLD = "HOLD"
    EMERGENCY_STOP = "EMERGENCY_STOP"
    EMERGENCY_ROTATE = "EMERGENCY_ROTATE"


MOVING = (State.F1, State.F2)


@dataclass(frozen=True)
class SupervisorParams:
    """Thresholds and timings of the state machine (units in the names)."""

    gamma: float = 0.02  # F1 → F2 at ξ ≤ γ (discrete gait steps never settle closer to W^c than this)
    epsilon: float = 1e-5  # goal set φ < ε …
    goal_position_tol_m: float = 0.03  # … or position and heading both within these tolerances
    goal_heading_tol_rad: float = 0.05
    min_dwell_f1_s: float = 2.0  # F1 lasts at least this long before going back to F2
    flip_confirm: int = 2  # consecutive samples with σ of the other sign before F2 → F1
    emergency_stop_s: float = 0.5  # stand still this long before rotating in place
    emergency_turn_radps: float = 0.4  # rotation rate while searching for the landmark
    slow_below_phi: float = 1e-3  # use the slowest gait below this level of φ
    # Near the field-of-view limits of φ (the edge of Q) the discrete gaits and the latency carry the robot over
    # the thin barrier of φ before φ can react; there: the slowest gait, a lower turn-rate limit, and (F2) a
    # regulation target below the current level, so that f̂₂ moves back inside instead of along the edge.
    edge_slow_rad: float = 0.0  # a beacon this close (rad) to a field-of-view limit of φ → slowest gait …
    edge_turn_radps: float = 0.6  # … and at most this turn rate
    edge_guard_rad: float = 0.0  # F2: a beacon this close → regulate towards edge_guard_factor·φ
    edge_guard_factor: float = 0.3
    # Latency compensation: control acts on the pose predicted from the measured one by dead reckoning over the
    # commands already sent but not yet visible in it (those since frame time − actuation_lag_s).
    actuation_lag_s: float = 0.0  # command → motion delay of the legs (their first-order response); 0: off
    # Settling (before DONE): command a standstill, then declare DONE only if the measured pose stays within
    # the goal tolerances for settle_dwell_s; otherwise resume the approach on f₁.
    settle_dwell_s: float = 0.0
    # While the robot stands, the estimates differ only by noise (several cm at 2.5 m from the landmark, more
    # than the tolerance), so the judgement is on their mean; a single noisy sample neither ends nor breaks it.
    # Pose filter: the estimate scatters by centimetres at a few metres from the landmark, enough to flip the
    # sign of f₁'s forward speed from frame to frame (the robot dithers short of the goal). Control acts on
    # q̂ ← q̂⁻ + K (q_measured − q̂⁻), q̂⁻ the previous q̂ dead-reckoned (eq. 11) over the commands sent between
    # the two frames; K = 1 turns it off. The field-of-view test (Q) always uses the measured pose.
    pose_filter_gain: float = 1.0
    pose_filter_max_gap_s: float = 0.5  # restart from the measurement after a gap this long (hold, emergency)
    settle_exit_scale: float = 2.0  # leave SETTLE early once the mean of ≥ settle_min_samples is this far out
    settle_min_samples: int = 3
    escape_input: tuple[float, float] = (0.0, 0.2)  # u₃ = (α₁ m/s, α₂ rad/s) of eq. 39, used where f̄₂ vanishes (on W^c)
    experimental: ExperimentalParams = field(default_factory=ExperimentalParams)

    def __post_init__(self) -> None:
        if not 0 < self.gamma < 1 or not 0 < self.epsilon < 1:
            raise ControlError(f"need 0 < γ, ε < 1, got γ={self.gamma}, ε={self.epsilon}")
        escape_input(*self.escape_input)  # validates: finite, not both zero
        if self.min_dwell_f1_s < 0 or self.emergency_stop_s < 0 or self.flip_confirm < 1:
            raise ControlError("min_dwell_f1_s, emergency_stop_s must be ≥ 0 and flip_confirm ≥ 1")
        if not self.emergency_turn_radps > 0:
            raise ControlError(f"emergency_turn_radps must be > 0, got {self.emergency_turn_radps}")
        for name in ("edge_slow_rad", "edge_guard_rad", "actuation_lag_s", "settle_dwell_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ControlError(f"{name} must be finite and ≥ 0, got {v}")
        if not 0 < self.pose_filter_gain <= 1:
            raise ControlError(f"pose_filter_gain must lie in (0, 1], got {self.pose_filter_gain}")
        if not self.pose_filter_max_gap_s > 0:
            raise ControlError(f"pose_filter_max_gap_s must be > 0, got {self.pose_filter_max_gap_s}")
        if not self.settle_exit_scale >= 1 or self.settle_min_samples < 1:
            raise ControlError(
                f"settle_exit_scale must be ≥ 1 and settle_min_samples ≥ 1, got {self.settle_exit_scale}, "
                f"{self.settle_min_samples}"
            )
        if not self.edge_turn_radps > 0:
            raise ControlError(f"edge_turn_radps must be > 0, got {self.edge_turn_radps}")
        if not 0 < self.edge_guard_factor < 1:
            raise ControlError(f"edge_guard_factor must lie in (0, 1), got {self.edge_guard_factor}")


@dataclass(frozen=True)
class Observation:
    """What the supervisor knows at one instant: a pose estimate, whether it is fresh, whether the landmark is seen.

    ``mean_bearing_rad`` (mean of the last seen ζ) tells which way to turn when searching. ``frame_t_s``: when
    the camera frame behind ``q`` was captured (same clock as ``t_s``); with it, and ``actuation_lag_s`` > 0,
    control acts on the pose predicted from the commands sent since (:meth:`Supervisor.sent`).
    """

    t_s: float
    q: tuple[float, float, float] | None
    fresh: bool
    visible: bool
    mean_bearing_rad: float | None = None
    frame_t_s: float | None = None


@dataclass(frozen=True)
class Decision:
    state: State
    stop: bool
    forward_mps: float
    turn_radps: float
    reason: str
    phi: float | None = None
    xi: float | None = None
    sigma: float | None = None


@dataclass(frozen=True)
class _Memory:
    state: State = State.IDLE
    entered_s: float = 0.0
    sigma_sign: float = 1.0
    flips: int = 0
    resume: State = State.F2
    turn_sign: float = 1.0
    phi_target: float | None = None
    settle_q: tuple[tuple[float, float, float], ...] = ()  # poses measured in SETTLE so far


def mean_pose(poses: tuple[tuple[float, float, float], ...]) -> tuple[float, float, float]:
    """Mean position and circular mean heading of a non-empty set of poses."""
    a = np.asarray(poses, dtype=float)
    return (float(a[:, 0].mean()), float(a[:, 1].mean()), float(np.angle(np.exp(1j * a[:, 2]).mean())))


def predict_pose(
    q: tuple[float, float, float], commands: list[tuple[float, float, float]], t0: float, t1: float
) -> tuple[float, float, float]:
    """Dead reckoning (eq. 11) of ``q`` over [t0, t1] under piecewise-constant commands (t_s, forward, turn).

    ``commands`` is sorted by time; each holds from its time to the next one's. Exact arcs per piece.
    """
    x, y, th = (float(v) for v in q)
    for i, (tc, v, w) in enumerate(commands):
        t_end = commands[i + 1][0] if i + 1 < len(commands) else t1
        a, b = max(tc, t0), min(t_end, t1)
        if b <= a:
            continue
        dt = b - a
        if abs(w * dt) < 1e-9:
            x, y = x - np.sin(th + 0.5 * w * dt) * v * dt, y + np.cos(th + 0.5 * w * dt) * v * dt
        else:
            r = v / w
            x, y = x + r * (np.cos(th + w * dt) - np.cos(th)), y + r * (np.sin(th + w * dt) - np.sin(th))
        th += w * dt
    return (float(x), float(y), float(th))


def fov_margin_rad(nav: NavigationFunction, q: np.ndarray) -> float | None:
    """How far (rad) the outermost beacon is inside the field-of-view limits of φ; None if φ has no such limits."""
    zmax, zmin, landmark = (getattr(nav, a, None) for a in ("zeta_max", "zeta_min", "landmark"))
    if zmax is None or zmin is None or landmark is None:
        return None
    z = camera_map(q[0], landmark)
    return float(min(zmax - z[0], z[2] - zmin))


class Supervisor:
    """Wraps a navigation function, a σ and the §IV-B controller; ``step`` maps observations to decisions."""

    def __init__(self, nav: NavigationFunction | None, sigma: Sigma | None, params: SupervisorParams) -> None:
        self.params = params
        self.nav = nav
        self.sigma = sigma
        self._m = _Memory()
        self._sent: list[tuple[float, float, float]] = []  # (t_s, forward m/s, turn rad/s) actually commanded
        self._qf: tuple[float, float, float] | None = None  # filtered pose at frame time _qf_t
        self._qf_t = 0.0

    @property
    def state(self) -> State:
        return self._m.state

    def set_goal(self, nav: NavigationFunction, sigma: Sigma, t_s: float) -> None:
        """A new goal: the navigation function and σ built for it; start on f̄₂ (§IV-A.4)."""
        self.nav, self.sigma = nav, sigma
        self._m = _Memory(state=State.F2, entered_s=t_s, sigma_sign=0.0)
        self._qf = None

    def clear_goal(self) -> None:
        self._m = _Memory()

    def sent(self, t_s: float, forward_mps: float, turn_radps: float) -> None:
        """Record the command actually sent at ``t_s`` (after gait quantisation), for latency compensation.

        Keeps the last two seconds (far more than any usable latency).
        """
        self._sent.append((float(t_s), float(forward_mps), float(turn_radps)))
        while len(self._sent) > 1 and self._sent[1][0] < t_s - 2.0:
            self._sent.pop(0)

    def filtered(self, obs: Observation) -> tuple[float, float, float] | None:
        """The pose filter's estimate at the observation's frame time (obs.q itself when the filter is off).

        Restarts from the measurement at the first frame, after a gap of ``pose_filter_max_gap_s`` and after a
        new goal; a frame seen twice is not counted twice.
        """
        p = self.params
        if obs.q is None or obs.frame_t_s is None or p.pose_filter_gain >= 1:
            return obs.q
        meas = tuple(float(v) for v in obs.q)
        t = obs.frame_t_s
        if self._qf is None or t - self._qf_t > p.pose_filter_max_gap_s or t < self._qf_t:
            self._qf, self._qf_t = meas, t  # type: ignore[assignment]
            return self._qf
        if t == self._qf_t:
            return self._qf
        lag = p.actuation_lag_s
        prior = predict_pose(self._qf, self._sent, self._qf_t - lag, t - lag) if self._sent else self._qf
        k = p.pose_filter_gain
        dth = float(np.angle(np.exp(1j * (meas[2] - prior[2]))))
        self._qf = (prior[0] + k * (meas[0] - prior[0]), prior[1] + k * (meas[1] - prior[1]), prior[2] + k * dth)
        self._qf_t = t
        return self._qf

    def predicted(self, obs: Observation) -> tuple[float, float, float] | None:
        """The pose control should act on: the filtered pose advanced by the commands not yet visible in it."""
        base = self.filtered(obs)
        lag = self.params.actuation_lag_s
        if base is None or obs.frame_t_s is None or lag <= 0 or not self._sent:
            return base
        return predict_pose(base, self._sent, obs.frame_t_s - lag, obs.t_s)

    def _near_goal(self, q: np.ndarray, scale: float = 1.0) -> bool:
        p, goal = self.params, self.nav.goal  # type: ignore[union-attr]
        return bool(
            np.hypot(q[0] - goal[0], q[1] - goal[1]) <= scale * p.goal_position_tol_m
            and abs(np.angle(np.exp(1j * (q[2] - goal[2])))) <= scale * p.goal_heading_tol_rad
        )

    def _go(self, state: State, t_s: float, **kw: object) -> None:
        self._m = replace(self._m, state=state, entered_s=t_s, **kw)  # type: ignore[arg-type]

    @staticmethod
    def _stop(state: State, reason: str, **kw: float | None) -> Decision:
        return Decision(state, True, 0.0, 0.0, reason, **kw)

    def step(self, obs: Observation) -> Decision:
        p = self.params
        m = self._m
        t = obs.t_s
        if m.state == State.IDLE or self.nav is None or self.sigma is None:
            return self._stop(State.IDLE, "no goal")
        if m.state == State.DONE:
            return self._stop(State.DONE, "inside the goal neighbourhood")

        # -- inputs missing or stale: hold still, remember where we were
        if not obs.fresh:
            if m.state != State.HOLD:
                self._go(State.HOLD, t, resume=m.state)
            return self._stop(State.HOLD, "no fresh pose estimate")
        if m.state == State.HOLD:
            self._go(m.resume, t)
            m = self._m

        # -- landmark lost, or seen from outside Q (e.g. a beacon past the field-of-view limit of φ): stop, then
        #    rotate in place until the pose is usable again (§IV-A.3)
        usable = obs.visible and obs.q is not None
        if usable:
            q = np.asarray(obs.q, dtype=float)[None, :]
            phi_a, grad, inside = self.nav.evaluate(q)
            usable = bool(inside[0])
        if not usable:
            why = "landmark not visible" if not obs.visible or obs.q is None else "pose outside the visibility set Q"
            if m.state not in (State.EMERGENCY_STOP, State.EMERGENCY_ROTATE):
                turn = 1.0
                if obs.mean_bearing_rad is not None and np.isfinite(obs.mean_bearing_rad):
                    turn = 1.0 if obs.mean_bearing_rad >= np.pi / 2 else -1.0  # beacons last seen left → turn left
                self._go(State.EMERGENCY_STOP, t, turn_sign=turn)
                return self._stop(State.EMERGENCY_STOP, why)
            if m.state == State.EMERGENCY_STOP and t - m.entered_s < p.emergency_stop_s:
                return self._stop(State.EMERGENCY_STOP, why)
            if m.state == State.EMERGENCY_STOP:
                self._go(State.EMERGENCY_ROTATE, t)
            turn = self._m.turn_sign * p.emergency_turn_radps
            return Decision(State.EMERGENCY_ROTATE, False, 0.0, float(turn), f"searching: {why}")
        if m.state in (State.EMERGENCY_STOP, State.EMERGENCY_ROTATE):
            self._go(State.F2, t, sigma_sign=0.0, flips=0)
            m = self._m

        # -- settling before DONE: stand still and watch the *measured* pose (no prediction: nothing is moving)
        if m.state == State.SETTLE:
            self.filtered(obs)  # keep the filter current while standing
            samples = (*m.settle_q, (float(q[0, 0]), float(q[0, 1]), float(q[0, 2])))
            mean = np.asarray(mean_pose(samples))
            phi_now = float(phi_a[0])
            if t - m.entered_s >= p.settle_dwell_s:
                if self._near_goal(mean):
                    self._go(State.DONE, t)
                    return self._stop(State.DONE, "settled inside the goal neighbourhood", phi=phi_now)
                self._go(State.F1, t)  # stood still outside the tolerances: resume the approach
                m = self._m
            elif len(samples) >= p.settle_min_samples and not self._near_goal(mean, p.settle_exit_scale):
                self._go(State.F1, t)  # clearly coasted out: resume the approach at once
                m = self._m
            else:
                self._m = replace(m, settle_q=samples)
                return self._stop(State.SETTLE, "settling: standing still, averaging the estimates", phi=phi_now)

        # -- control acts on the pose predicted past the latency (if it is inside Q; else on the measured one)
        qp = self.predicted(obs)
        if qp is not None and qp != obs.q:
            q_pred = np.asarray(qp, dtype=float)[None, :]
            phi_p, grad_p, inside_p = self.nav.evaluate(q_pred)
            if inside_p[0]:
                q, phi_a, grad = q_pred, phi_p, grad_p

        phi = float(phi_a[0])
        g = grad
        th = q[:, 2]
        xi = float(xi_parts(g[:, 0], g[:, 1], g[:, 2], th)[0])
        sig = float(self.sigma(q, g)[0])
        tele = {"phi": phi, "xi": xi, "sigma": sig}

        if phi < p.epsilon or self._near_goal(q[0]):
            if p.settle_dwell_s > 0:
                self._go(State.SETTLE, t, settle_q=())
                return self._stop(State.SETTLE, "reached the goal neighbourhood: stopping to settle", **tele)
            self._go(State.DONE, t)
            return self._stop(State.DONE, "reached the goal neighbourhood", **tele)

        if m.state == State.F2:
            if m.sigma_sign == 0.0:  # phase entry: fix the direction and the level to hold (at most φ*)
                target = min(phi, p.experimental.phi_target)
                self._go(State.F2, t, sigma_sign=1.0 if sig >= 0 else -1.0, flips=0, phi_target=target)
                m = self._m
            flips = m.flips + 1 if np.sign(sig) == -m.sigma_sign else 0
            if flips >= p.flip_confirm:
                self._go(State.F1, t, flips=0)
                m = self._m
            else:
                self._m = replace(m, flips=flips)
                m = self._m
        elif m.state == State.F1 and xi <= p.gamma and t - m.entered_s >= p.min_dwell_f1_s:
            self._go(State.F2, t, sigma_sign=0.0, flips=0)
            return self.step(obs)

        margin = fov_margin_rad(self.nav, q)
        near_edge = margin is not None and margin < p.edge_slow_rad
        slow = phi < p.slow_below_phi or near_edge
        speed = p.experimental.speeds_mps[0] if slow else p.experimental.speeds_mps[-1]
        max_turn = min(p.experimental.max_turn_radps, p.edge_turn_radps) if near_edge else p.experimental.max_turn_radps
        if m.state == State.F2:
            ex = p.experimental
            target = ex.phi_target if m.phi_target is None else m.phi_target
            if margin is not None and margin < p.edge_guard_rad:
                target = min(target, p.edge_guard_factor * phi)
            u = regulated_f2_inputs(g, th, phi_a, np.array([m.sigma_sign]), replace(ex, phi_target=target))
            reason = "f̂₂: across the level set (eq. 63)"
        else:
            b1g = -np.sin(th) * g[:, 0] + np.cos(th) * g[:, 1]
            u = np.stack([-b1g, -g[:, 2]], axis=-1)  # u₁ = −B†∇φ (eq. 40)
            reason = "f₁: down the gradient (eq. 40)"
        if m.state == State.F2 and float(np.abs(u).max()) < 1e-12:
            # on W^c itself f̄₂ = 0: leave it with the constant input u₃ (eq. 39, strategy step 1)
            a1, a2 = p.escape_input
            return Decision(State.F2, False, float(a1), float(a2), "u₃: escaping the center manifold", **tele)
        cmd = discrete_speed_scaling(u, speed, max_turn)[0]
        if not np.isfinite(cmd).all():
            return self._stop(m.state, "controller produced a non-finite command", **tele)
        return Decision(m.state, False, float(cmd[0]), float(cmd[1]), reason, **tele)
