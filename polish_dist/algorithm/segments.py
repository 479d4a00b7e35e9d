"""Segments: where the search starts (Algorithm 1, lines 6-9) and what one segment produces.

``start_indices`` cuts a trajectory of actual length T into the start states s_0, s_t, ..., s_kt
with k = ceil(T/t) - 1. ``run_segment`` runs the MCTS expert for t steps from one start state
and returns, per step, the training data (observation, the K searched actions with visit
counts, the fitted Gaussian target, the root's value, the reward), and for the segment the
search's return beside the policy's own return from the same start (paper Figure 3a) and the
mean KL between search target and policy (Figure 3b).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from polish_dist.algorithm.envs.model import SnapshotModel
from polish_dist.algorithm.envs.snapshot_env import Snapshot, SnapshotEnv
from polish_dist.errors import ConfigError
from polish_dist.algorithm.numpy_policy import NumpyPolicy
from polish_dist.algorithm.rollout import policy_steps
from polish_dist.algorithm.learning.targets import visit_target
from polish_dist.algorithm.search.trees import search_tree
from polish_dist.algorithm.search.settings import SearchConfig


def start_indices(trajectory_length: int, t: int) -> list[int]:
    """Indices of the start states: [0, t, 2t, ..., kt], k = ceil(T/t) - 1."""
    if t < 1:
        raise ConfigError(f"segment length t = {t!r}: must be >= 1")
    if trajectory_length < 1:
        return []
    k = math.ceil(trajectory_length / t) - 1
    return [i * t for i in range(k + 1)]


@dataclass
class SegmentResult:
    """One segment's search data. Rows are the expert's steps (fewer than t if it terminated)."""

    obs: np.ndarray  # (n, obs_dim) root observation at each step
    actions: np.ndarray  # (n, K, act_dim) the searched actions at each root
    visits: np.ndarray  # (n, K) simulations through each action (the expansion visit not counted)
    q: np.ndarray  # (n, K) the search's mean return through each action, in value units
    policy_mean: np.ndarray  # (n, act_dim) the policy's mean action at each root, at search time
    policy_std: np.ndarray  # (act_dim,) the policy's std at search time
    target_mean: np.ndarray  # (n, act_dim) Gaussian fitted with weights (N+1)/sum(N+1)
    target_std: np.ndarray  # (n, act_dim)
    root_value: np.ndarray  # (n,) the search's value of each root (visit-weighted Q)
    value: np.ndarray  # (n,) the network's V at each root, at search time
    taken: np.ndarray  # (n, act_dim) the action the expert took (most visited)
    taken_index: np.ndarray  # (n,) its index among the K
    rewards: np.ndarray  # (n,) raw env rewards
    last_value: float  # network V of the state after the last step (0 when terminated)
    terminated: bool  # the episode ended inside the segment
    search_return: float  # sum of the expert's raw rewards
    # The policy's own raw return over the same t steps from the same start: pi as it is rolled
    # out (sampled actions, Algorithm 1 line 3), and its deterministic mean action.
    policy_return: float
    policy_mean_return: float
    # (search's discounted return + discounted value of its end) - the same for the policy's
    # mean action, in value units: > 0 where the search found a better way through the segment
    segment_advantage: float
    kl: float  # mean over steps of KL(policy || search target) at the roots
    env_steps: int  # every env step the search took
    seconds: float  # wall-clock of the whole call: the search and the policy's two rollouts
    search_seconds: float  # wall-clock of the search alone
    search_cpu_seconds: float  # this process's CPU time in the search alone
    reward_scale: float = 1.0  # the units of value / root_value (rewards * reward_scale)
    # Return-to-go from the segment's start: the search's segment then the policy's mean action
    # to T, and the mean action alone to T (raw rewards; measured when the guard is on or asked)
    return_to_go: float = float("nan")
    policy_return_to_go: float = float("nan")
    # whether the search is kept as the segment's target (the guard: return_to_go at least the
    # mean action's); a segment it rejects is trained toward the policy itself
    accepted: bool = True
    guard_env_steps: int = 0  # the two mean-action rollouts to T that measured it (real
    # simulator steps like the search's, counted apart)
    key: tuple = field(default=())  # (iteration, trajectory, segment), set by the caller

    def __len__(self) -> int:
        return len(self.rewards)


def gaussian_kl(mean_p, std_p, mean_q, std_q) -> np.ndarray:
    """KL(N(mean_p, std_p^2) || N(mean_q, std_q^2)) for diagonal Gaussians, summed over the last dim."""
    var_p, var_q = std_p**2, std_q**2
    return np.sum(np.log(std_q / std_p) + (var_p + (mean_p - mean_q) ** 2) / (2 * var_q) - 0.5,
                  axis=-1)


_ENVS: dict[tuple, SnapshotEnv] = {}


def env_for(snapshot: Snapshot, env_kwargs: dict | None = None,
            max_episode_steps: int | None = None) -> SnapshotEnv:
    """A per-process env cache, so a worker makes each env once."""
    key = (snapshot.env_id, tuple(sorted((env_kwargs or {}).items())), max_episode_steps)
    if key not in _ENVS:
        _ENVS[key] = SnapshotEnv(snapshot.env_id, env_kwargs, max_episode_steps)
    return _ENVS[key]


@dataclass
class PolicySegment:
    """The policy's own t steps from a segment's start: its raw return and, for comparing with
    the search on equal terms, its discounted return in value units plus the value of where
    it ended."""

    raw_return: float
    discounted: float  # sum of discount^i * reward_i * reward_scale
    steps: int
    last_value: float  # V of the state after the last step (0 when it terminated)


def policy_segment(env: SnapshotModel, start: Snapshot, policy: NumpyPolicy, t: int,
                   discount: float = 0.99, rng: np.random.Generator | None = None
                   ) -> PolicySegment:
    """The policy for up to t steps from ``start``: sampled actions when given an ``rng``, else
    its mean action."""
    obs = env.restore(start)
    total, disc, steps, last = 0.0, 0.0, 0, None
    for i, (_, _, _, last) in enumerate(policy_steps(env, policy, obs, t, rng)):
        total += last.reward
        disc += discount**i * last.reward * policy.reward_scale
        steps += 1
    last_value = 0.0 if last.terminated else float(policy.value(last.obs))
    return PolicySegment(total, disc, steps, last_value)


def policy_return(env: SnapshotModel, start: Snapshot, policy: NumpyPolicy, t: int,
                  rng: np.random.Generator | None = None) -> float:
    """Raw return of the policy for up to t steps from ``start`` (see ``policy_segment``)."""
    return policy_segment(env, start, policy, t, rng=rng).raw_return


def discounted_value(rewards: np.ndarray, last_value: float, discount: float,
                     reward_scale: float) -> float:
    """sum_i discount^i r_i * reward_scale + discount^n * last_value (value units)."""
    n = len(rewards)
    weights = discount ** np.arange(n)
    return float(weights @ rewards * reward_scale + discount**n * last_value)


def mean_action_to_go(env: SnapshotModel, start: Snapshot, policy: NumpyPolicy
                      ) -> tuple[float, int]:
    """The raw return of the policy's mean action from ``start`` to the end of the episode, and
    the env steps it took."""
    left = env.max_episode_steps - start.steps
    if left <= 0:
        return 0.0, 0
    seg = policy_segment(env, start, policy, left)
    return seg.raw_return, seg.steps


def _search_steps(tree, policy: NumpyPolicy, t: int) -> tuple[dict, list, bool, float]:
    """Up to t steps of the expert along its own trajectory: each root's data (rows of
    ``SegmentResult``'s per-step fields), the KL to the visit-count target at each root, whether
    the episode ended inside, and V of the state after the last step."""
    rows = {k: [] for k in ("obs", "actions", "visits", "q", "policy_mean", "mean", "std",
                            "root_value", "value", "taken", "taken_index", "rewards")}
    kls = []
    terminated = False
    last_value = 0.0
    for _ in range(t):
        step = tree.step()
        # the paper's target: the visit-count Gaussian (Figure 3b's KL is to it)
        mean_t, std_t = visit_target(step.actions, step.visits)
        policy_mean = policy.mean(step.obs)
        rows["obs"].append(step.obs)
        rows["actions"].append(step.actions)
        rows["visits"].append(step.visits)
        rows["q"].append(step.q)
        rows["policy_mean"].append(policy_mean)
        rows["mean"].append(mean_t)
        rows["std"].append(std_t)
        rows["root_value"].append(step.root_value)
        rows["value"].append(step.value)
        rows["taken"].append(step.actions[step.chosen])
        rows["taken_index"].append(step.chosen)
        rows["rewards"].append(step.reward)
        # (one candidate has no spread: its target's std is the floor, and a KL to it only
        # measures the floor)
        kls.append(float(gaussian_kl(policy_mean, policy.std, mean_t, std_t))
                   if len(step.actions) > 1 else float("nan"))
        child = tree.advance(step.chosen)
        if child.terminated:
            terminated, last_value = True, 0.0
            break
        last_value = child.value
        if child.truncated:
            break
    return rows, kls, terminated, last_value


def run_segment(start: Snapshot, policy, t: int, settings: SearchConfig, seed: int,
                env: SnapshotModel | None = None,
                measure_return_to_go: bool = False) -> SegmentResult:
    """Run the MCTS expert for t steps from ``start``; deterministic given its inputs and seed.
    The return-to-go of the search and of the mean action are measured when the guard needs
    them or ``measure_return_to_go`` asks."""
    if t < 1:
        raise ConfigError(f"segment length t = {t!r}: must be >= 1")
    if not isinstance(policy, NumpyPolicy):
        policy = policy.numpy()
    env = env or env_for(start)
    if env.env_id != start.env_id:
        raise ConfigError(f"start state is from {start.env_id!r} but the env is {env.env_id!r}")
    began, began_cpu = time.perf_counter(), time.process_time()
    tree = search_tree(env, policy, settings, np.random.default_rng(seed))
    tree.set_root(start)
    rows, kls, terminated, last_value = _search_steps(tree, policy, t)
    search_seconds = time.perf_counter() - began
    search_cpu_seconds = time.process_time() - began_cpu
    end = None if terminated else tree.root.snapshot  # where the search's segment ended
    # A separate random stream, so the comparison doesn't change the search.
    p_return = policy_return(env, start, policy, t, np.random.default_rng([seed, 1]))
    p_mean = policy_segment(env, start, policy, t, settings.discount)
    rewards = np.asarray(rows["rewards"], dtype=np.float64)
    rtg = p_rtg = float("nan")
    accepted, guard_steps = True, 0
    if measure_return_to_go or settings.guard == "return_to_go":
        after, after_steps = (0.0, 0) if end is None else mean_action_to_go(env, end, policy)
        rtg = float(rewards.sum()) + after
        p_rtg, p_steps = mean_action_to_go(env, start, policy)
        guard_steps = after_steps + p_steps
        accepted = settings.guard != "return_to_go" or rtg >= p_rtg
    seconds = time.perf_counter() - began
    return SegmentResult(
        obs=np.asarray(rows["obs"]),
        actions=np.asarray(rows["actions"]),
        visits=np.asarray(rows["visits"]),
        q=np.asarray(rows["q"]),
        policy_mean=np.asarray(rows["policy_mean"]),
        policy_std=policy.std.copy(),
        target_mean=np.asarray(rows["mean"]),
        target_std=np.asarray(rows["std"]),
        root_value=np.asarray(rows["root_value"]),
        value=np.asarray(rows["value"]),
        taken=np.asarray(rows["taken"]),
        taken_index=np.asarray(rows["taken_index"], dtype=np.int64),
        rewards=rewards,
        last_value=float(last_value),
        terminated=terminated,
        search_return=float(rewards.sum()),
        policy_return=float(p_return),
        policy_mean_return=float(p_mean.raw_return),
        # the search's trajectory against the policy's mean action from the same start, in
        # value units with the value of where each ended: the segment's evidence
        segment_advantage=discounted_value(rewards, last_value, settings.discount,
                                           policy.reward_scale)
        - (p_mean.discounted + settings.discount**p_mean.steps * p_mean.last_value),
        kl=float(np.mean(kls)),
        env_steps=tree.env_steps,
        seconds=seconds,
        search_seconds=search_seconds,
        search_cpu_seconds=search_cpu_seconds,
        reward_scale=policy.reward_scale,
        return_to_go=rtg,
        policy_return_to_go=p_rtg,
        accepted=accepted,
        guard_env_steps=guard_steps,
    )
