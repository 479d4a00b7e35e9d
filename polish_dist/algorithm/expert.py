"""Judging the search expert against the policy it is built on, as imitation needs it judged.

Imitation can raise a policy only as far as its expert is better than that policy, and a
segment's reward can't see a fall 200 steps later. So the expert is measured two ways, both
against the policy's *mean action* (what a deterministic evaluation sees) from the same states:

- ``expert_episode``: the expert acts for a whole episode from ``reset(seed)``, segment by
  segment of t steps as POLISH runs it (a fresh tree at each segment's start). With the guard on,
  a segment whose return-to-go is below the mean action's from the same state is replaced by the
  mean action's own t steps: what the guarded expert would teach. By the rollout algorithm's
  improvement property, exact on a deterministic simulator, a guarded episode's return is at
  least the mean action's from the same reset.
- a segment's return-to-go (``segments.run_segment`` with ``measure_return_to_go``): one
  segment of the expert, then the mean action to T, against the mean action from the segment's
  start to T.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from polish_dist.algorithm.envs.model import SnapshotModel
from polish_dist.algorithm.numpy_policy import NumpyPolicy
from polish_dist.algorithm.rollout import policy_steps
from polish_dist.algorithm.search.settings import SearchConfig
from polish_dist.algorithm.segments import run_segment
from polish_dist.seeds import derive_seed


@dataclass
class ExpertEpisode:
    seed: int
    episode_return: float
    length: int
    fell: bool  # terminated before the time limit
    segments: int
    rejected: int  # segments the guard replaced by the mean action's
    env_steps: int  # simulator steps of the search (its candidates' rollouts included) and the
    # replay of each step taken
    seconds: float
    guard_env_steps: int = 0  # the guard's mean-action rollouts to T, counted apart


@dataclass
class PolicyEpisode:
    seed: int
    episode_return: float
    length: int
    fell: bool


def mean_action_episode(env: SnapshotModel, policy: NumpyPolicy, seed: int) -> PolicyEpisode:
    """The policy's mean action for a whole episode from ``reset(seed)``."""
    obs = env.reset(seed=seed)
    total, n, fell = 0.0, 0, False
    for *_, r in policy_steps(env, policy, obs, env.max_episode_steps):
        total += r.reward
        n += 1
        fell = r.terminated
    return PolicyEpisode(seed, total, n, fell)


def expert_episode(env: SnapshotModel, policy: NumpyPolicy, settings: SearchConfig, t: int,
                   seed: int) -> ExpertEpisode:
    """The search expert for a whole episode from ``reset(seed)``, in segments of t steps."""
    began = time.perf_counter()
    env.reset(seed=seed)
    start = env.snapshot()
    total, length, fell, segments, rejected, env_steps, guard = 0.0, 0, False, 0, 0, 0, 0
    while True:
        seg = run_segment(start, policy, t, settings, derive_seed(seed, "expert", segments),
                          env=env)
        segments += 1
        env_steps += seg.env_steps
        guard += seg.guard_env_steps
        if seg.accepted:
            actions = seg.taken
        else:  # the guard: the mean action's own t steps from the same start
            rejected += 1
            actions = None
        # Replay the chosen steps on the env (exact: the same states the search reached).
        obs = env.restore(start)
        done = False
        for i in range(t):
            action = policy.mean(obs) if actions is None else actions[i]
            r = env.step(action)  # the replay of the chosen step (counted)
            env_steps += 1
            total += r.reward
            length += 1
            obs = r.obs
            if r.terminated or r.truncated:  # where a shorter segment ended, too
                fell, done = r.terminated, True
                break
        if done:
            break
        start = env.snapshot()
    return ExpertEpisode(seed, total, length, fell, segments, rejected, env_steps,
                         time.perf_counter() - began, guard)
