"""Rolling out the policy (Algorithm 1, line 3) and evaluating it; plain numpy, no Ray."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Generator

import numpy as np

from polish_dist.algorithm.envs.snapshot_env import Snapshot, SnapshotEnv
from polish_dist.algorithm.numpy_policy import NumpyPolicy


@dataclass
class Trajectory:
    """One episode of the policy: its return, the start states every t steps, and what the
    learner can train on beside the search data (the value function where the policy goes,
    PPO in the hybrid)."""

    starts: list[Snapshot]  # s_0, s_t, ..., s_kt (k = ceil(T/t) - 1, T the actual length)
    rewards: np.ndarray  # raw env rewards
    terminated: bool
    seconds: float = 0.0
    start_times: list[float] = field(default_factory=list)  # when each start was reached
    obs: np.ndarray | None = None  # (T, obs_dim) raw observations
    actions: np.ndarray | None = None  # (T, act_dim) the sampled actions (before clipping)
    log_probs: np.ndarray | None = None  # (T,) their log-density under the policy
    values: np.ndarray | None = None  # (T,) the network's V, in value units
    last_value: float = 0.0  # V of the state after the last step (0 when terminated)

    @property
    def length(self) -> int:
        return len(self.rewards)

    @property
    def episode_return(self) -> float:
        return float(self.rewards.sum())


def iter_rollout(env: SnapshotEnv, policy: NumpyPolicy, t: int, seed: int,
                 deterministic: bool = False) -> Generator[tuple[int, Snapshot], None, Trajectory]:
    """One episode from ``reset(seed)``, sampling actions with an RNG seeded by ``seed``.

    Yields ``(index, snapshot)`` for every t-th state (s_0, s_t, ...) the moment the rollout
    reaches it, so a driver can start that segment's search right away; returns the
    ``Trajectory``. Start states are exactly Algorithm 1's: step i is one iff i % t == 0, i < T.
    """
    began = time.perf_counter()
    rng = np.random.default_rng(seed)
    obs = env.reset(seed=seed)
    starts, rewards, times = [], [], []
    observations, actions, log_probs, values = [], [], [], []
    terminated = False
    for i in range(env.max_episode_steps):
        if i % t == 0:
            snap = env.snapshot()
            starts.append(snap)
            times.append(time.perf_counter() - began)
            yield len(starts) - 1, snap
        mean = policy.mean(obs)
        action = mean if deterministic else policy.sample(mean, 1, rng)[0]
        observations.append(obs)
        actions.append(action)
        log_probs.append(float(policy.log_prob(action, mean)))
        values.append(float(policy.value(obs)))
        r = env.step(action)
        rewards.append(r.reward)
        obs = r.obs
        if r.terminated or r.truncated:
            terminated = r.terminated
            break
    last_value = 0.0 if terminated else float(policy.value(obs))
    return Trajectory(starts, np.asarray(rewards), terminated, time.perf_counter() - began, times,
                      np.asarray(observations), np.asarray(actions), np.asarray(log_probs),
                      np.asarray(values), last_value)


def rollout(env: SnapshotEnv, policy: NumpyPolicy, t: int, seed: int,
            deterministic: bool = False) -> Trajectory:
    """``iter_rollout`` run to the end."""
    gen = iter_rollout(env, policy, t, seed, deterministic)
    while True:
        try:
            next(gen)
        except StopIteration as stop:
            return stop.value


def evaluate(env: SnapshotEnv, policy: NumpyPolicy, episodes: int, seed: int,
             deterministic: bool = True) -> list[float]:
    """Episode returns of the policy (its mean action by default, as SB3's evaluate_policy)."""
    returns = []
    rng = np.random.default_rng(seed)
    for e in range(episodes):
        obs = env.reset(seed=seed + e)
        total = 0.0
        for _ in range(env.max_episode_steps):
            mean = policy.mean(obs)
            r = env.step(mean if deterministic else policy.sample(mean, 1, rng)[0])
            total += r.reward
            obs = r.obs
            if r.terminated or r.truncated:
                break
        returns.append(total)
    return returns
