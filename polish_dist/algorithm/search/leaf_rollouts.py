"""Valuing a node's K children by what follows them: h steps of the policy's mean action on the
simulator, then the value network (Bertsekas' rollout algorithm; MuJoCo MPC's Predictive
Sampling is of the same family).

The authors' search values a child by V alone. A PPO policy's V is accurate only near its own
actions, so K children one step apart are ranked mostly by V's errors, and over a whole episode
those choices lead into states from which the hopper falls (docs/results.md). A rollout sees the
consequences V misses: a child from which the mean action falls within h steps is worth the
rewards until the fall and nothing after.

A child's value, in the policy's value units (rewards * reward_scale):

    sum_{j < h} discount^j r_j + discount^h V(s_h)

where the rollout stops early at a termination (no tail: a fallen state is worth 0) or at the
time limit (the tail is V there, as the tree values a child at the time limit). h = 0 is V(child),
today's search.

The K rollouts advance in lockstep: one batched policy forward and one ``step_states`` call (the
C kernel where it is built) per step for every rollout still running. ``plain_leaf_values`` is
the same computation one rollout at a time through ``env.step``; the two agree bit for bit
(``tests/test_leaf_rollouts.py``), which is why the forward passes use ``mean_rows``.
"""

from __future__ import annotations

import numpy as np

from polish_dist.algorithm.envs.model import SnapshotModel
from polish_dist.algorithm.envs.snapshot_env import Children
from polish_dist.algorithm.numpy_policy import NumpyPolicy


def leaf_values(env: SnapshotModel, policy: NumpyPolicy, children: Children, h: int,
                discount: float) -> tuple[np.ndarray, int]:
    """Each child's value by an h-step mean-action rollout plus the V tail (0 for a
    terminated child); and the number of env steps the rollouts took."""
    k = len(children)
    scale = policy.reward_scale
    total = np.zeros(k)
    weight = np.ones(k)  # discount^j at each rollout's current step
    tail = ~children.terminated  # rollouts whose last state gets V
    live = np.flatnonzero(~children.terminated & ~children.truncated)
    obs, physics, derived = children.obs, children.physics, children.derived
    if live.size < k:  # rows are written in place below: never into the children's arrays
        obs, physics, derived = obs.copy(), physics.copy(), derived.copy()
    steps = 0
    for j in range(h):
        if live.size == 0:
            break
        # all rows running (the common case): whole arrays, no gathers and scatters
        rows = slice(None) if live.size == k else live
        actions = policy.mean_rows(obs[rows])
        nxt = env.step_states(physics[rows], derived[rows], children.steps + j, actions)
        steps += len(live)
        total[rows] += weight[rows] * (nxt.rewards * scale)
        weight[rows] *= discount
        if live.size == k:
            obs, physics, derived = nxt.obs, nxt.physics, nxt.derived
        else:
            obs[live], physics[live], derived[live] = nxt.obs, nxt.physics, nxt.derived
        tail[live[nxt.terminated]] = False
        live = live[~(nxt.terminated | nxt.truncated)]
    values = total.copy()
    if tail.any():
        values[tail] += weight[tail] * policy.value_rows(obs[tail])
    return values, steps


def plain_leaf_values(env: SnapshotModel, policy: NumpyPolicy, children: Children, h: int,
                      discount: float) -> tuple[np.ndarray, int]:
    """``leaf_values`` one child at a time: restore, then ``env.step`` the mean action (the
    reference the lockstep version is tested against, and ``bench search``'s slow path)."""
    scale = policy.reward_scale
    values = np.zeros(len(children))
    steps = 0
    for i in range(len(children)):
        if children.terminated[i]:
            continue
        obs = env.restore(children.snapshot(i))
        total, weight, alive = 0.0, 1.0, not children.truncated[i]
        for _ in range(h):
            if not alive:
                break
            r = env.step(policy.mean_rows(obs[None])[0])
            steps += 1
            total += weight * (r.reward * scale)
            weight *= discount
            obs = r.obs
            if r.terminated:
                weight = 0.0
            alive = not (r.terminated or r.truncated)
        if weight != 0.0:
            total += weight * policy.value_rows(obs[None])[0]
        values[i] = total
    return values, steps
