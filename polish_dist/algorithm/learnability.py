"""How much of an expert's improvement a student could learn: the part that is a function of
the state.

A student fitted to an expert's choices learns their conditional mean E[a* | s]. Whatever the
expert's choice does beyond that mean — which of K random draws happened to win on this exact
simulator state, re-drawn by the next seed — no network can fit. So an expert is measured at
fixed states with several seeds:

- ``systematic_share``: of its deviation from the policy's mean, d = (a - mean) / std, the share
  of E|d|^2 that the seed-average E[d | s] carries (unbiased for the number of seeds: a
  deterministic expert scores 1, one that adds fresh noise at each call 0);
- ``denoised_episode``: the policy's mean action plus the seed-averaged target deviation, acting
  for a whole episode: what a student that learned everything learnable would do; with
  ``in_neighbourhood``, everything that also holds a hair away from the exact state.

An expert here is anything that, given a state and a seed, returns an ``ExpertChoice``: the
shipped search (``search_choice``) or a candidate measured beside it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from polish_dist.algorithm.envs.model import SnapshotModel
from polish_dist.algorithm.envs.snapshot_env import Snapshot
from polish_dist.algorithm.numpy_policy import NumpyPolicy


@dataclass
class ExpertChoice:
    """What an expert says at one state."""

    taken: np.ndarray  # (act_dim,) the action it would take
    target: np.ndarray  # (act_dim,) the mean of the target a student is trained toward
    env_steps: int  # simulator steps it spent


# (env, state, seed) -> ExpertChoice; the env is free to be moved (the caller restores it)
Expert = Callable[[SnapshotModel, Snapshot, int], ExpertChoice]


def search_choice(policy: NumpyPolicy, settings, target_spec) -> Expert:
    """The shipped search as an ``Expert``: one step of it from the state (t = 1, the guard
    off: the guard judges whole segments), its taken action and its training target as the
    learner computes it (``target_spec``: ``TrainConfig.target_spec()``)."""
    from polish_dist.algorithm.learning.targets import search_target
    from polish_dist.algorithm.segments import run_segment

    one_step = replace(settings, guard="none")

    def choose(env: SnapshotModel, state: Snapshot, seed: int) -> ExpertChoice:
        seg = run_segment(state, policy, 1, one_step, seed, env=env)
        low, high = env.action_space.low, env.action_space.high
        mean, _, _ = search_target(target_spec, seg.actions, seg.visits, seg.q,
                                   seg.policy_mean, seg.policy_std, low, high, seg.taken_index)
        return ExpertChoice(seg.taken[0], mean[0], seg.env_steps)

    return choose


def action_spread(policy: NumpyPolicy, settings) -> Callable[[SnapshotModel, Snapshot, int],
                                                            tuple[float, int]]:
    """How much the choice of action matters at a state: the spread (std) of the root
    candidates' Q in one step of the search (``settings``, the guard off), and the simulator
    steps it took. The shift target's offsets are in Q normalised per node, so they are as
    large where every action does as well as any other as where one choice is worth much: a
    student's error costs return in proportion to this spread, not to the offset."""
    from polish_dist.algorithm.segments import run_segment

    one_step = replace(settings, guard="none")

    def spread(env: SnapshotModel, state: Snapshot, seed: int) -> tuple[float, int]:
        seg = run_segment(state, policy, 1, one_step, seed, env=env)
        return float(np.std(seg.q[0])), seg.env_steps

    return spread


def seed_averaged(expert: Expert, seeds: int) -> Expert:
    """``expert`` called ``seeds`` times at the same state (seeds derived from the one given) and
    averaged: the label of the denoised expert, E[target | s] estimated, with the per-seed luck
    averaged out. Its taken action is the average of the clipped targets, the action
    ``denoised_episode`` takes."""
    from polish_dist.seeds import derive_seed

    def choose(env: SnapshotModel, state: Snapshot, seed: int) -> ExpertChoice:
        low, high = env.action_space.low, env.action_space.high
        calls = [expert(env, state, derive_seed(seed, "averaged", j)) for j in range(seeds)]
        return ExpertChoice(np.mean([np.clip(c.target, low, high) for c in calls], axis=0),
                            np.mean([c.target for c in calls], axis=0),
                            sum(c.env_steps for c in calls))

    return choose


def nearby_copy(env: SnapshotModel, state: Snapshot, scale: float, seed: int) -> Snapshot:
    """``state`` with N(0, scale^2) on qpos and qvel, drawn from ``seed``: the one copy both
    ``in_neighbourhood`` and ``deviations`` search for a call with that seed."""
    return env.perturbed(state, scale, np.random.default_rng([seed, 7]))


def in_neighbourhood(expert: Expert, policy: NumpyPolicy, scale: float) -> Expert:
    """``expert`` searching a copy of the state with N(0, scale^2) added to qpos and qvel
    (seeded by the call's seed, as ``deviations`` draws its copies), its choice carried back
    to the exact state as the same deviation from the policy's mean. Averaged over seeds
    (``seed_averaged``), it is E[target | neighbourhood of s]: what survives a change of the
    state no observation shows, which a network, a smooth function, could learn."""
    if not scale > 0:
        raise ValueError(f"neighbourhood scale {scale!r}: must be > 0")

    def choose(env: SnapshotModel, state: Snapshot, seed: int) -> ExpertChoice:
        mean = policy.mean(env.restore(state))
        copy = nearby_copy(env, state, scale, seed)
        shift = mean - policy.mean(env.restore(copy))
        c = expert(env, copy, seed)
        return ExpertChoice(c.taken + shift, c.target + shift, c.env_steps)

    return choose


def deviations(env: SnapshotModel, policy: NumpyPolicy, expert: Expert, states: list[Snapshot],
               seeds: list[list[int]], perturb: float = 0.0) -> dict:
    """The expert at each state with each of its seeds (``seeds[i]``: state i's): deviations of
    its taken action and of its target from the policy's mean, in policy stds, as the env sees
    them (both clipped to the action bounds: a saturated dimension can't differ). Arrays
    (states, seeds, act_dim) under "taken" and "target"; "env_steps" in all.

    ``perturb`` > 0: each seed searches its own copy of the state with N(0, perturb^2) added to
    qpos and qvel (seeded by it), deviations taken from the mean at the copy: what is systematic
    then holds in the state's neighbourhood, not only at its exact bits."""
    low, high = env.action_space.low, env.action_space.high
    taken, target, steps = [], [], 0
    for state, state_seeds in zip(states, seeds):
        row_a, row_t = [], []
        for seed in state_seeds:
            if perturb > 0:
                state_j = nearby_copy(env, state, perturb, seed)
            else:
                state_j = state
            mean = np.clip(policy.mean(env.restore(state_j)), low, high)
            c = expert(env, state_j, seed)
            steps += c.env_steps
            row_a.append((np.clip(c.taken, low, high) - mean) / policy.std)
            row_t.append((np.clip(c.target, low, high) - mean) / policy.std)
        taken.append(row_a)
        target.append(row_t)
    return {"taken": np.asarray(taken), "target": np.asarray(target), "env_steps": steps}


def systematic_share(d: np.ndarray) -> float:
    """The share of E|d|^2 in E|E[d | s]|^2, from d of shape (states, seeds, dims).

    With S seeds per state, |mean over seeds|^2 overstates |E[d | s]|^2 by the within-state
    variance / S; subtracting that estimate (ddof = 1) makes the numerator unbiased. A
    deterministic expert gives 1, pure per-call noise about 0 (and can dip below it)."""
    d = np.asarray(d, dtype=np.float64)
    if d.ndim != 3 or d.shape[1] < 2:
        raise ValueError(f"deviations of shape {d.shape}: need (states, seeds >= 2, dims)")
    seeds = d.shape[1]
    mean = d.mean(axis=1)
    within = d.var(axis=1, ddof=1).sum(axis=-1)
    systematic = np.sum(mean * mean, axis=-1) - within / seeds
    total = np.sum(d * d, axis=-1).mean(axis=1)
    return float(systematic.sum() / total.sum()) if total.sum() > 0 else float("nan")


@dataclass
class DenoisedEpisode:
    seed: int
    episode_return: float
    length: int
    fell: bool
    env_steps: int  # the expert's calls (every seed) and the steps taken
    # each visited state's raw observation and the seed-averaged target (not clipped, as the
    # learner gets targets): labels a student can be fitted to, with the per-seed luck averaged
    obs: np.ndarray | None = None
    targets: np.ndarray | None = None


def denoised_episode(env: SnapshotModel, policy: NumpyPolicy, expert: Expert, seed: int,
                     expert_seeds: Callable[[int], list[int]]) -> DenoisedEpisode:
    """A whole episode from ``reset(seed)`` acting, at each step n, with the policy's mean action
    plus the expert's target deviation averaged over ``expert_seeds(n)``: no student that
    learns E[target | s] exactly can do better than this episode shows."""
    obs = env.reset(seed=seed)
    low, high = env.action_space.low, env.action_space.high
    total, n, fell, steps = 0.0, 0, False, 0
    rows, labels = [], []
    while True:
        state = env.snapshot()
        mean = np.clip(policy.mean(obs), low, high)
        offsets, targets = [], []
        for s in expert_seeds(n):
            c = expert(env, state, s)
            steps += c.env_steps
            offsets.append(np.clip(c.target, low, high) - mean)
            targets.append(c.target)
        rows.append(obs)
        labels.append(np.mean(targets, axis=0))
        env.restore(state)
        r = env.step(mean + np.mean(offsets, axis=0))
        steps += 1
        total += r.reward
        n += 1
        obs = r.obs
        if r.terminated or r.truncated:
            fell = r.terminated
            break
    return DenoisedEpisode(seed, total, n, fell, steps, np.asarray(rows), np.asarray(labels))


@dataclass
class Rescue:
    """One early end of an actor's episode, and whether the expert, taking over ``notice``
    steps before it, keeps the episode up where a nearby copy of the state alone does not."""

    seed: int  # the reset
    end: int  # the step the env terminated the actor's episode at
    expert_kept_up: bool  # the expert for notice + hold steps, then the actor for after
    control_kept_up: bool  # the actor alone for as long, from a nearby copy of the state
    env_steps: int  # the expert's calls and every step taken


def rescue(env: SnapshotModel, actor: NumpyPolicy, expert: Expert, seed: int, notice: int,
           hold: int = 20, after: int = 100, scale: float = 1e-3) -> Rescue | None:
    """The actor's mean action from ``reset(seed)``; where the env terminates its episode (not
    T) at step n >= ``notice``, two tries from the state ``notice`` steps before: the expert's
    taken action for ``notice + hold`` steps and then the actor's for ``after``, and, as the
    control, the actor alone for as long from a copy of that state with N(0, scale^2) on qpos
    and qvel. Each "kept up" if the env does not terminate it within the window. None where
    the episode reaches T or ends sooner than ``notice``.

    Why the control: a chaotic episode may end somewhere else after any small change, so an
    expert that keeps it up only counts beyond what a change no observation shows does."""
    from collections import deque

    from polish_dist.seeds import derive_seed

    obs = env.reset(seed=seed)
    last = deque(maxlen=notice)  # (the states of the last ``notice`` steps: the first is the start)
    n = 0
    while True:
        last.append(env.snapshot())
        r = env.step(actor.mean(obs))
        obs, n = r.obs, n + 1
        if r.truncated and not r.terminated:
            return None
        if r.terminated:
            break
    if n < notice:
        return None
    start = last[0]
    steps = n

    def kept_up(first: Snapshot, acting: Callable[[int, np.ndarray], np.ndarray]) -> bool:
        nonlocal steps
        o = env.restore(first)
        for j in range(notice + hold + after):
            r = env.step(acting(j, o))
            steps += 1
            o = r.obs
            if r.terminated:
                return False
            if r.truncated:
                return True
        return True

    def expert_then_actor(j: int, o: np.ndarray) -> np.ndarray:
        nonlocal steps
        if j >= notice + hold:
            return actor.mean(o)
        here = env.snapshot()
        c = expert(env, here, derive_seed(seed, "rescue", j))
        steps += c.env_steps
        env.restore(here)
        return c.taken

    saved = kept_up(start, expert_then_actor)
    control = kept_up(nearby_copy(env, start, scale, seed), lambda j, o: actor.mean(o))
    return Rescue(seed, n, saved, control, steps)
