r"""Semi-MDP discounting for stable-baselines3 (an optional dependency: ``pip install -e ".[rl]"``).

A :class:`~sim._envs.PrimitiveEnv` step lasts ``τ = info["duration"]`` seconds, from a fraction of a second (cut
by a crash or the time limit) to several seconds. A fixed per-step γ then discounts a 3 s step like a 0.2 s one:
the task is a semi-MDP. The convention here is one discount per *second*, ``γ_s``, and the value after a step of
``τ`` seconds is discounted by ``γ_s ** τ``:

.. math:: Q(s, a) = E[r + γ_s^{τ} \max_{a'} Q(s', a')]

- DQN: :class:`SemiMDPReplayBuffer` stores ``τ`` from each transition's ``info`` and hands SB3 the per-sample
  discount ``γ_s ** τ`` (SB3 ≥ 2.6 reads ``ReplayBufferSamples.discounts``), so the DQN's own ``gamma`` is not
  used.
- PPO: :class:`SemiMDPRolloutBuffer` computes GAE(λ) with ``γ_s ** τ_t`` per step; :class:`SemiMDPCallback`
  fills in the ``τ_t`` of each step. Pass ``gamma=γ_s`` to PPO as well: SB3 bootstraps a time-limit truncation
  with its own ``gamma`` (exact for a 1 s step).

:func:`semi_mdp_kwargs` returns the keyword arguments for either algorithm.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer, RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from mplib.errors import ParameterError

__all__ = ["SemiMDPCallback", "SemiMDPReplayBuffer", "SemiMDPRolloutBuffer", "semi_mdp_kwargs"]


def _check_gamma(gamma_per_second: Any) -> float:
    if isinstance(gamma_per_second, bool) or not isinstance(gamma_per_second, int | float) \
            or not 0.0 < float(gamma_per_second) <= 1.0:
        raise ParameterError(f"The 'gamma_per_second' parameter must be a number in (0, 1] [1/s]. "
                             f"Got {gamma_per_second!r} instead.")
    return float(gamma_per_second)


def _durations(infos: list[dict[str, Any]], key: str) -> np.ndarray:
    out = np.array([float(info.get(key, 1.0)) for info in infos], dtype=np.float32)
    return np.where(np.isfinite(out) & (out >= 0), out, 1.0).astype(np.float32)


class SemiMDPReplayBuffer(ReplayBuffer):
    """SB3 replay buffer whose samples carry the semi-MDP discount ``γ_s ** τ``.

    Parameters
    ----------
    *args, **kwargs
        Those of ``stable_baselines3.common.buffers.ReplayBuffer``.
    gamma_per_second : float
        ``γ_s`` in (0, 1] [1/s].
    duration_key : str
        The ``info`` key holding the step's duration τ [s].
    """

    def __init__(self, *args: Any, gamma_per_second: float = 0.9, duration_key: str = "duration",
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.gamma_per_second = _check_gamma(gamma_per_second)
        self.duration_key = duration_key
        self.durations = np.ones((self.buffer_size, self.n_envs), dtype=np.float32)

    def add(self, obs: np.ndarray, next_obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
            done: np.ndarray, infos: list[dict[str, Any]]) -> None:
        """Store a transition and its duration (from ``infos``)."""
        self.durations[self.pos] = _durations(infos, self.duration_key)
        super().add(obs, next_obs, action, reward, done, infos)

    def _get_samples(self, batch_inds: np.ndarray, env: Any = None) -> ReplayBufferSamples:
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))  # noqa: NPY002 - SB3 seeds it
        next_obs: Any
        if self.optimize_memory_usage:
            next_obs = self._normalize_obs(self.observations[(batch_inds + 1) % self.buffer_size, env_indices, :], env)
        else:
            next_obs = self._normalize_obs(self.next_observations[batch_inds, env_indices, :], env)
        discounts = (self.gamma_per_second ** self.durations[batch_inds, env_indices]).astype(np.float32)
        dones = self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])
        obs: Any = self._normalize_obs(self.observations[batch_inds, env_indices, :], env)
        return ReplayBufferSamples(
            observations=self.to_torch(obs),
            actions=self.to_torch(self.actions[batch_inds, env_indices, :]),
            next_observations=self.to_torch(next_obs),
            dones=self.to_torch(dones.reshape(-1, 1)),  # only true ends, not time-limit truncations
            rewards=self.to_torch(self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env)),
            discounts=self.to_torch(discounts.reshape(-1, 1)),
        )


class SemiMDPRolloutBuffer(RolloutBuffer):
    """SB3 rollout buffer computing GAE(λ) with the per-step discount ``γ_s ** τ_t``.

    Parameters
    ----------
    *args, **kwargs
        Those of ``stable_baselines3.common.buffers.RolloutBuffer``.
    gamma_per_second : float
        ``γ_s`` in (0, 1] [1/s].

    Attributes
    ----------
    durations : ndarray of shape (n_steps, n_envs)
        τ of each stored step [s], filled by :class:`SemiMDPCallback` (1 s where it is not used).
    """

    def __init__(self, *args: Any, gamma_per_second: float = 0.9, **kwargs: Any) -> None:
        self.gamma_per_second = _check_gamma(gamma_per_second)
        super().__init__(*args, **kwargs)

    def reset(self) -> None:
        """Clear the buffer (durations back to 1 s)."""
        super().reset()
        self.durations = np.ones((self.buffer_size, self.n_envs), dtype=np.float32)

    def compute_returns_and_advantage(self, last_values: th.Tensor, dones: np.ndarray) -> None:
        """GAE(λ) advantages and λ-returns with ``γ_t = γ_s ** τ_t``."""
        values_last = last_values.clone().cpu().numpy().flatten()
        gammas = self.gamma_per_second ** self.durations
        last_gae_lam = np.zeros(self.n_envs, dtype=np.float32)
        for step in reversed(range(self.buffer_size)):
            if step == self.buffer_size - 1:
                next_non_terminal = 1.0 - dones.astype(np.float32)
                next_values = values_last
            else:
                next_non_terminal = 1.0 - self.episode_starts[step + 1]
                next_values = self.values[step + 1]
            gamma = gammas[step]
            delta = self.rewards[step] + gamma * next_values * next_non_terminal - self.values[step]
            last_gae_lam = delta + gamma * self.gae_lambda * next_non_terminal * last_gae_lam
            self.advantages[step] = last_gae_lam
        self.returns = self.advantages + self.values


class SemiMDPCallback(BaseCallback):
    """Copy each step's ``info["duration"]`` into a :class:`SemiMDPRolloutBuffer` (PPO, A2C).

    Parameters
    ----------
    duration_key : str
        The ``info`` key holding the step's duration τ [s].
    """

    def __init__(self, duration_key: str = "duration") -> None:
        super().__init__()
        self.duration_key = duration_key

    def _on_step(self) -> bool:
        buffer = getattr(self.model, "rollout_buffer", None)
        infos = self.locals.get("infos")
        if isinstance(buffer, SemiMDPRolloutBuffer) and infos is not None and buffer.pos < buffer.buffer_size:
            buffer.durations[buffer.pos] = _durations(infos, self.duration_key)  # add() follows this callback
        return True


def semi_mdp_kwargs(algo: str, gamma_per_second: float) -> dict[str, Any]:
    """Keyword arguments that make an SB3 algorithm discount by ``γ_s ** τ``.

    Parameters
    ----------
    algo : {"dqn", "ppo"}
        The algorithm (DQN and other replay-buffer ones; PPO and A2C).
    gamma_per_second : float
        ``γ_s`` in (0, 1] [1/s].

    Returns
    -------
    dict
        For DQN ``replay_buffer_class`` and ``replay_buffer_kwargs``; for PPO ``gamma``,
        ``rollout_buffer_class`` and ``rollout_buffer_kwargs`` (add :class:`SemiMDPCallback` to ``learn``).
    """
    gamma = _check_gamma(gamma_per_second)
    if algo == "dqn":
        return {"replay_buffer_class": SemiMDPReplayBuffer, "replay_buffer_kwargs": {"gamma_per_second": gamma}}
    if algo == "ppo":
        return {"gamma": gamma, "rollout_buffer_class": SemiMDPRolloutBuffer,
                "rollout_buffer_kwargs": {"gamma_per_second": gamma}}
    raise ParameterError(f"The 'algo' parameter of semi_mdp_kwargs must be 'dqn' or 'ppo'. Got {algo!r} instead.")


def discount(gamma_per_second: float, duration_s: float) -> float:
    """``γ_s ** τ``: the discount of a step lasting ``duration_s`` seconds."""
    return math.pow(_check_gamma(gamma_per_second), float(duration_s))
