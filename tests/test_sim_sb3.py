"""Semi-MDP discounting for stable-baselines3 (skipped without the rl extra)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import torch as th  # noqa: E402  (after the skip)
from gymnasium import spaces  # noqa: E402
from stable_baselines3.common.buffers import RolloutBuffer  # noqa: E402

from mplib.errors import ParameterError  # noqa: E402
from sim import SemiMDPReplayBuffer, SemiMDPRolloutBuffer, semi_mdp_kwargs  # noqa: E402

OBS = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
ACT = spaces.Discrete(4)


def filled(buffer: RolloutBuffer, rewards: np.ndarray, values: np.ndarray, starts: np.ndarray) -> RolloutBuffer:
    for k in range(len(rewards)):
        buffer.add(np.zeros((1, 3), np.float32), np.zeros((1, 1)), rewards[k:k + 1], starts[k:k + 1],
                   th.tensor(values[k:k + 1]), th.zeros(1))
    return buffer


@pytest.mark.parametrize("tau", [1.0, 2.0, 0.5])
def test_rollout_buffer_with_constant_duration_matches_sb3_at_gamma_to_the_tau(tau: float) -> None:
    rng = np.random.default_rng(0)
    n = 16
    rewards, values = rng.normal(size=n).astype(np.float32), rng.normal(size=n).astype(np.float32)
    starts = (rng.random(n) < 0.2).astype(np.float32)
    ours = SemiMDPRolloutBuffer(n, OBS, ACT, gamma_per_second=0.9, gae_lambda=0.95)
    ours.reset()
    ours.durations[:] = tau
    reference = RolloutBuffer(n, OBS, ACT, gamma=0.9 ** tau, gae_lambda=0.95)
    reference.reset()
    last = th.tensor([0.7])
    for buf in (ours, reference):
        filled(buf, rewards, values, starts).compute_returns_and_advantage(last, np.array([False]))
    np.testing.assert_allclose(ours.advantages, reference.advantages, rtol=1e-5, atol=1e-6)


def test_rollout_buffer_discounts_each_step_by_its_own_duration() -> None:
    buf = SemiMDPRolloutBuffer(2, OBS, ACT, gamma_per_second=0.5, gae_lambda=1.0)
    buf.reset()
    buf.durations[:, 0] = [2.0, 1.0]
    filled(buf, np.array([1.0, 1.0], np.float32), np.zeros(2, np.float32), np.zeros(2, np.float32))
    buf.compute_returns_and_advantage(th.tensor([4.0]), np.array([False]))
    # G1 = 1 + 0.5^1 · 4 = 3; G0 = 1 + 0.5^2 · G1 = 1.75
    np.testing.assert_allclose(buf.returns[:, 0], [1.75, 3.0], rtol=1e-6)


def test_replay_buffer_samples_carry_gamma_to_the_duration() -> None:
    buf = SemiMDPReplayBuffer(8, OBS, ACT, gamma_per_second=0.8, handle_timeout_termination=True)
    for k in range(8):
        buf.add(np.zeros((1, 3), np.float32), np.zeros((1, 3), np.float32), np.array([[0]]),
                np.array([float(k)]), np.array([False]), [{"duration": 0.5 * k}])
    batch = buf.sample(32)
    rewards = batch.rewards.numpy().reshape(-1)  # reward k was stored with duration 0.5 k
    np.testing.assert_allclose(batch.discounts.numpy().reshape(-1), 0.8 ** (0.5 * rewards), rtol=1e-6)


def test_semi_mdp_kwargs() -> None:
    assert semi_mdp_kwargs("dqn", 0.9)["replay_buffer_class"] is SemiMDPReplayBuffer
    ppo = semi_mdp_kwargs("ppo", 0.9)
    assert ppo["gamma"] == 0.9 and ppo["rollout_buffer_class"] is SemiMDPRolloutBuffer
    for bad in ((("sac", 0.9)), ("dqn", 1.5), ("ppo", True)):
        with pytest.raises(ParameterError):
            semi_mdp_kwargs(*bad)  # type: ignore[arg-type]
