"""The safety shield: safe proposals pass untouched, unsafe ones become in-lane braking that passes the check.

Planner level on the regression scenes of ``test_planner_safety`` (a braking leader, a cut-in into a short gap),
a property over random scenes, and the env level: an agent that always accelerates in dense traffic does not
crash behind the shield, and pays ``shield_penalty`` for each veto.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers the envs)
import numpy as np
import pytest
from conftest import car as _car
from conftest import scene as _scene
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sim  # noqa: F401  (registers the mplib envs)
from mplib.errors import ParameterError
from planner import PlannerConfig, SafetyShield, WorldState
from planner._search import _plan_collides, _with_hard_stop, build_context
from planner._shield import resample

warnings.filterwarnings("ignore", category=DeprecationWarning)

def _straight(ego: tuple[float, float, float, float], accel: float, seconds: float = 1.0, dy: float = 0.0
              ) -> np.ndarray:
    """A proposal: straight on at constant acceleration, drifting ``dy`` [m] sideways (a smooth lane change)."""
    x, y, th, v = ego
    t = np.arange(0.0, seconds + 1e-9, 0.1)
    vt = np.maximum(v + accel * t, 0.0)
    s = x + np.concatenate([[0.0], np.cumsum(0.5 * (vt[1:] + vt[:-1]) * 0.1)])
    lat = y + dy * (1 - np.cos(np.pi * t / seconds)) / 2
    heading = th + np.arctan2(np.gradient(lat, t), np.maximum(vt, 0.5))
    heading[0] = th
    return np.column_stack([t, s, lat, heading, vt])


def _passes(state: WorldState, plan: np.ndarray, cfg: PlannerConfig) -> bool:
    ctx = build_context(state, cfg, cfg.horizon_s + cfg.dt)
    k = int(round(cfg.horizon_s / cfg.dt))
    return not _plan_collides(ctx, cfg, _with_hard_stop(resample(plan, cfg.dt)[: k + 1], k, cfg))


def test_safe_proposal_passes_untouched(base_state):
    x = float(base_state.ego[0])
    ego = (x, 4.0, 0.0, 25.0)
    state = _scene(base_state, ego, [_car(x + 150.0, 1, 25.0)])
    proposal = _straight(ego, 0.0)
    decision = SafetyShield()(state, proposal)
    assert not decision.intervened and not decision.emergency
    assert decision.plan is proposal or np.array_equal(decision.plan, proposal)


def test_braking_leader_is_vetoed(base_state):
    """Accelerating at 2 m/s² 30 m behind a car that brakes to a stop: replaced by braking that passes."""
    x = float(base_state.ego[0])
    ego = (x, 4.0, 0.0, 26.0)
    others = [_car(x + 30.0, 1, 20.0, target_speed=0.0), _car(x + 2.0, 0, 26.0), _car(x + 2.0, 2, 26.0)]
    state = _scene(base_state, ego, others)
    cfg = PlannerConfig.for_env("highway-fast-v0")
    shield = SafetyShield(cfg)
    decision = shield(state, _straight(ego, 2.0))
    assert decision.intervened
    plan = decision.plan
    assert plan[10, 4] < 26.0 - 3.0, "the replacement does not brake within the first second"
    assert np.all(np.abs(plan[:, 2] - 4.0) < 0.5), "the replacement leaves the lane"
    assert decision.emergency or _passes(state, plan, cfg)


def test_cut_in_into_a_short_gap_is_vetoed(base_state):
    """A lane change into lane 0 whose follower is 9 m behind at 30 m/s: vetoed; the same move into a free lane
    passes."""
    x = float(base_state.ego[0])
    ego = (x, 4.0, 0.0, 28.0)
    short = [_car(x + 70.0, 1, 20.0), _car(x + 12.0, 0, 25.0), _car(x - 9.0, 0, 30.0)]
    cfg = PlannerConfig.for_env("highway-fast-v0")
    shield = SafetyShield(cfg)
    change = _straight(ego, 0.0, seconds=2.0, dy=-4.0)
    assert shield(_scene(base_state, ego, short), change).intervened
    assert not shield(_scene(base_state, ego, [_car(x + 70.0, 1, 20.0)]), change).intervened


def test_bad_proposal_is_refused(base_state):
    with pytest.raises(ValueError, match=r"\(n, 5\)"):
        SafetyShield()(base_state, np.zeros((4, 3)))
    bad = _straight((float(base_state.ego[0]), 4.0, 0.0, 20.0), 0.0)
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        SafetyShield()(base_state, bad)


scene = st.tuples(
    st.floats(10.0, 30.0),  # ego speed
    st.floats(-3.0, 3.0),  # proposed acceleration
    st.sampled_from([-4.0, 0.0, 4.0]),  # proposed lateral move
    st.lists(st.tuples(st.floats(-60.0, 90.0), st.sampled_from([0, 1, 2]), st.floats(0.0, 30.0),
                       st.floats(0.0, 30.0)), min_size=0, max_size=6),
)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(scene)
def test_what_the_shield_lets_through_passes_the_check(base_state, params):
    v, accel, dy, cars = params
    x = float(base_state.ego[0])
    others = [_car(x + dx, ln, vo, target_speed=tv) for dx, ln, vo, tv in cars if abs(dx) > 6.0 or ln != 1]
    ego = (x, 4.0, 0.0, v)
    state = _scene(base_state, ego, others)
    cfg = PlannerConfig.for_env("highway-fast-v0")
    decision = SafetyShield(cfg)(state, _straight(ego, accel, seconds=1.5, dy=dy))
    if not decision.emergency:
        assert _passes(state, decision.plan, cfg)
    if decision.intervened:  # in-lane braking
        assert np.all(np.diff(decision.plan[:, 4]) <= 1e-9)


# --- the env ------------------------------------------------------------------------------------------
def test_env_rejects_a_non_bool_shield():
    with pytest.raises(ParameterError, match="safety_shield"):
        gym.make("mplib/PrimitiveHighwayFast-v0", config={"safety_shield": "yes"})


def test_always_accelerating_agent_does_not_crash_behind_the_shield():
    """Dense traffic, lane kept, +5 m/s every second: unshielded it rear-ends; shielded it never crashes."""
    from sim import DiscretePrimitiveActions

    def run(shield: bool, seed: int) -> tuple[bool, int, list[float]]:
        env = gym.make("mplib/PrimitiveHighwayFast-v0",
                       config={"safety_shield": shield, "vehicles_density": 2.0, "duration": 20})
        env = DiscretePrimitiveActions(env, lanes=(0,), speed_changes=(5.0,), primitives=())
        env.reset(seed=seed)
        shielded, penalties = 0, []
        while True:
            _, _, terminated, truncated, info = env.step(0)
            shielded += info["shielded"]
            penalties.append(info["reward_terms"]["shield"])
            if info["shielded"]:
                assert info["reward_terms"]["shield"] == pytest.approx(-1.0)
            if terminated or truncated:
                env.close()
                return bool(info["crashed"]), shielded, penalties

    unshielded = [run(False, seed)[0] for seed in (3, 4)]
    assert any(unshielded), "the scenes are not dangerous enough to test the shield"
    for seed in (3, 4):
        crashed, shielded, penalties = run(True, seed)
        assert not crashed and shielded > 0
        assert sum(p != 0.0 for p in penalties) == shielded


def test_shielded_env_passes_the_gymnasium_checker():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("mplib/PrimitiveHighwayFast-v0", config={"safety_shield": True, "duration": 4})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped, skip_render_check=True)
    _, info = env.reset(seed=0)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert isinstance(info["shielded"], bool) and isinstance(info["shield_emergency"], bool)
