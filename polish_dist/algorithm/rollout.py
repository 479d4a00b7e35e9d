"""Rolling out the policy (Algorithm 1, line 3) and evaluating it; plain numpy, no Ray."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Generator

import numpy as np

from polish_dist.algorithm.envs.model import SnapshotModel
from polish_dist.algorithm.envs.snapshot_env import Snapshot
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


def policy_steps(env: SnapshotModel, policy: NumpyPolicy, obs: np.ndarray, max_steps: int,
                 rng: np.random.Generator | None = None):
    """The policy acting from the env's current state (after a reset or a restore, whose
    observation is ``obs``): yields ``(obs, mean, action, result)`` per step, up to
    ``max_steps`` or the end of the episode. Its mean action, or a sample when given ``rng``."""
    for _ in range(max_steps):
        mean = policy.mean(obs)
        action = mean if rng is None else policy.sample(mean, 1, rng)[0]
        result = env.step(action)
        yield obs, mean, action, result
        obs = result.obs
        if result.terminated or result.truncated:
            return


def iter_rollout(env: SnapshotModel, policy: NumpyPolicy, t: int, seed: int,
                 deterministic: bool = False) -> Generator[tuple[int, Snapshot], None, Trajectory]:
    """One episode from ``reset(seed)``, sampling actions with an RNG seeded by ``seed``.

    Yields ``(index, snapshot)`` for every t-th state (s_0, s_t, ...) the moment the rollout
    reaches it, so a driver can start that segment's search right away; returns the
    ``Trajectory``. Start states are exactly Algorithm 1's: step i is one iff i % t == 0, i < T.
    """
    began = time.perf_counter()
    rng = None if deterministic else np.random.default_rng(seed)
    obs = env.reset(seed=seed)
    starts, rewards, times = [], [], []
    observations, actions, log_probs, values = [], [], [], []
    terminated = False

    def start():
        starts.append(env.snapshot())
        times.append(time.perf_counter() - began)
        return len(starts) - 1, starts[-1]

    yield start()
    for i, (obs_i, mean, action, r) in enumerate(
            policy_steps(env, policy, obs, env.max_episode_steps, rng), start=1):
        observations.append(obs_i)
        actions.append(action)
        log_probs.append(float(policy.log_prob(action, mean)))
        values.append(float(policy.value(obs_i)))
        rewards.append(r.reward)
        obs, terminated = r.obs, r.terminated
        if not (r.terminated or r.truncated) and i % t == 0:
            yield start()
    last_value = 0.0 if terminated else float(policy.value(obs))
    return Trajectory(starts, np.asarray(rewards), terminated, time.perf_counter() - began, times,
                      np.asarray(observations), np.asarray(actions), np.asarray(log_probs),
                      np.asarray(values), last_value)


def rollout(env: SnapshotModel, policy: NumpyPolicy, t: int, seed: int,
            deterministic: bool = False) -> Trajectory:
    """``iter_rollout`` run to the end."""
    gen = iter_rollout(env, policy, t, seed, deterministic)
    while True:
        try:
            next(gen)
        except StopIteration as stop:
            return stop.value


def episodes(env: SnapshotModel, policy: NumpyPolicy, count: int, seed: int,
             deterministic: bool = True) -> list[tuple[float, int]]:
    """(return, length) of ``count`` episodes from ``reset(seed + e)``: the policy's mean action
    by default (as SB3's evaluate_policy), else sampled actions from one RNG seeded by ``seed``.
    The lengths are the real env steps the episodes cost."""
    rng = None if deterministic else np.random.default_rng(seed)
    out = []
    for e in range(count):
        obs = env.reset(seed=seed + e)
        total, length = 0.0, 0
        for *_, r in policy_steps(env, policy, obs, env.max_episode_steps, rng):
            total += r.reward
            length += 1
        out.append((total, length))
    return out


def episode_returns(env: SnapshotModel, policy: NumpyPolicy, count: int, seed: int,
                    deterministic: bool = True) -> list[float]:
    """The returns of ``episodes``."""
    return [ret for ret, _ in episodes(env, policy, count, seed, deterministic)]
