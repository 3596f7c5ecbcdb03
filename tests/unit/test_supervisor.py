"""The supervisory state machine (§IV-A.4) with the §IV-B controller, closed loop on a unicycle at 10 Hz."""

from __future__ import annotations

import numpy as np
import pytest

from control.camera_map import LINEAR_LANDMARK, camera_map
from control.errors import ControlError
from control.navigation import ThreeBeaconNavigation
from control.sigma import ManifoldSigma, destabilising_sign
from control.stable_manifold import stable_manifold_for_navigation
from control.supervisor import Observation, State, Supervisor, SupervisorParams

NAV = ThreeBeaconNavigation.from_goal_pose(LINEAR_LANDMARK, [0.0, -1.6, 0.0], kappa=1000.0)
_M = stable_manifold_for_navigation(NAV, 2)
SIGMA = ManifoldSigma(_M, destabilising_sign(NAV, _M))
DT = 0.1


def make() -> Supervisor:
    sup = Supervisor(None, None, SupervisorParams())
    sup.set_goal(NAV, SIGMA, 0.0)
    return sup


def observe(q: np.ndarray, t: float, *, fresh: bool = True, occluded: bool = False) -> Observation:
    visible = bool(NAV.inside(q[None, :])[0]) and not occluded
    zbar = float(np.mean(camera_map(q, LINEAR_LANDMARK)))
    return Observation(t, tuple(q) if visible else None, fresh, visible, zbar)


def move(q: np.ndarray, v: float, w: float) -> np.ndarray:
    return q + DT * np.array([-np.sin(q[2]) * v, np.cos(q[2]) * v, w])


def run(sup: Supervisor, q: np.ndarray, steps: int, occlude: range = range(0)) -> tuple[np.ndarray, list[State]]:
    states = []
    for k in range(steps):
        d = sup.step(observe(q, k * DT, occluded=k in occlude))
        assert np.isfinite([d.forward_mps, d.turn_radps]).all()
        if d.stop:
            assert d.forward_mps == 0 and d.turn_radps == 0
        states.append(d.state)
        if d.state == State.DONE:
            break
        q = move(q, d.forward_mps, d.turn_radps)
        assert NAV.inside(q[None, :])[0] or k in occlude, "the landmark left the field of view"
    return q, states


@pytest.mark.parametrize("start", [(-1.0, -2.5, -0.3), (0.3, -3.2, 0.0), (0.0, -3.5, -0.2)])
def test_reaches_goal_starting_on_f2(start: tuple[float, float, float]) -> None:
    sup = make()
    q, states = run(sup, np.array(start), 3000)
    assert states[0] == State.F2  # initiated with f̄₂
    assert State.F1 in states  # crossed the stable-manifold approximation
    assert states[-1] == State.DONE
    p = sup.params
    assert np.hypot(q[0], q[1] + 1.6) <= p.goal_position_tol_m + 1e-9 or NAV.value(q) < p.epsilon


def test_emergency_stop_then_rotate_then_recover() -> None:
    sup = make()
    q = np.array([0.3, -3.2, 0.0])
    n_stop = int(sup.params.emergency_stop_s / DT)
    states = []
    for k in range(40):
        occluded = 5 <= k < 20
        d = sup.step(observe(q, k * DT, occluded=occluded))
        states.append(d.state)
        if occluded and k < 5 + n_stop:
            assert d.state == State.EMERGENCY_STOP and d.stop
        elif occluded:
            assert d.state == State.EMERGENCY_ROTATE and d.forward_mps == 0 and d.turn_radps != 0
        q = move(q, d.forward_mps, d.turn_radps) if not occluded else q  # pretend the rotation finds nothing
    assert states[20] == State.F2  # seen again: restart on f̄₂


def test_turns_towards_where_the_beacons_were_last_seen() -> None:
    sup = make()
    t = 0.0
    for zbar, sign in ((2.0, 1.0), (1.0, -1.0)):
        sup.set_goal(NAV, SIGMA, t)
        obs = Observation(t, None, True, False, zbar)
        sup.step(obs)
        d = sup.step(Observation(t + 1.0, None, True, False, zbar))
        assert d.state == State.EMERGENCY_ROTATE and np.sign(d.turn_radps) == sign
        t += 2.0


def test_stale_input_holds_and_resumes() -> None:
    sup = make()
    q = np.array([0.3, -3.2, 0.0])
    assert sup.step(observe(q, 0.0)).state == State.F2
    d = sup.step(observe(q, 0.1, fresh=False))
    assert d.state == State.HOLD and d.stop
    assert sup.step(observe(q, 0.2)).state == State.F2


def test_a_refused_frame_just_after_accepted_ones_is_a_hold_not_an_emergency() -> None:
    """With refusal_hold_s, one frame without the landmark (the vision refused it) stops the robot for that frame
    and the state it was in resumes; a refusal that lasts longer than refusal_hold_s is the emergency, as
    without it (refusal_hold_s = 0: the paper's behaviour, an emergency at once)."""
    sup = Supervisor(None, None, SupervisorParams(refusal_hold_s=0.15))
    sup.set_goal(NAV, SIGMA, 0.0)
    q = np.array([0.3, -3.2, 0.0])
    states = []
    for k in range(12):
        refused = k in (3, 7, 8, 9)  # one refused frame, then three in a row (0.3 s > 0.15 s)
        d = sup.step(observe(q, k * DT, occluded=refused))
        states.append(d.state)
        q = move(q, d.forward_mps, d.turn_radps)
    assert states[:3] == [State.F2] * 3 and states[3] == State.HOLD and states[4] == State.F2
    assert states[7] == State.HOLD and states[8] == State.EMERGENCY_STOP  # 0.2 s after the last accepted frame
    assert states[10] == State.F2  # seen again after the emergency: restart on f̄₂
    assert sup.search_report().search_s > 0
    paper = make()  # refusal_hold_s = 0
    q = np.array([0.3, -3.2, 0.0])
    paper.step(observe(q, 0.0))
    assert paper.step(observe(q, 0.1, occluded=True)).state == State.EMERGENCY_STOP
    with pytest.raises(ControlError, match="refusal_hold_s"):
        SupervisorParams(refusal_hold_s=-0.1)


def test_no_goal_means_stop() -> None:
    sup = Supervisor(None, None, SupervisorParams())
    d = sup.step(observe(np.array([0.0, -2.0, 0.0]), 0.0))
    assert d.state == State.IDLE and d.stop


def test_pose_outside_q_is_an_emergency_that_rotates_not_a_command() -> None:
    sup = make()
    outside = Observation(0.0, (0.0, -1.6, 1.3), True, True, 1.0)  # visible, but turned past the FOV limit
    d = sup.step(outside)
    assert d.state == State.EMERGENCY_STOP and d.stop
    d = sup.step(Observation(1.0, (0.0, -1.6, 1.3), True, True, 1.0))
    assert d.state == State.EMERGENCY_ROTATE and d.forward_mps == 0 and d.turn_radps < 0  # beacons on the right
    d = sup.step(Observation(1.1, (0.3, -3.2, 0.0), True, True, np.pi / 2))
    assert d.state == State.F2 and not d.stop


def test_bad_parameters() -> None:
    with pytest.raises(ControlError):
        SupervisorParams(gamma=0.0)
    with pytest.raises(ControlError):
        SupervisorParams(emergency_turn_radps=0.0)


class _CenterManifoldNav:
    """A navigation function whose gradient is parallel to A everywhere: every pose lies on W^c."""

    goal = np.array([0.0, -1.6, 0.0])

    def evaluate(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        th = q[:, 2]
        g = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=1)
        return np.full(len(q), 0.5), g, np.ones(len(q), dtype=bool)


def test_escape_input_on_the_center_manifold() -> None:
    sup = Supervisor(None, None, SupervisorParams())
    sigma = lambda q, g: np.ones(len(q))  # noqa: E731
    sup.set_goal(_CenterManifoldNav(), sigma, 0.0)  # type: ignore[arg-type]
    d = sup.step(Observation(0.0, (0.3, -2.0, 0.1), True, True, None))
    assert d.state == State.F2 and not d.stop
    assert (d.forward_mps, d.turn_radps) == sup.params.escape_input
    with pytest.raises(ValueError):
        SupervisorParams(escape_input=(0.0, 0.0))
