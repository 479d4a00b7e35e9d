"""Search throughput against the physics-only ceiling, measured side by side in one run.

The search's rate counts every env step it takes (all K children of every expansion). The
ceiling replays exactly the same (parent state, action) pairs the search stepped, as
``mj_setState`` + ``frame_skip`` x ``mj_step`` and nothing else (in C when the search's kernel
is built, from Python when it isn't), so the ratio is the share of the search's time that is
physics: 1.0 would mean the tree, sampling, networks, observations and rewards cost nothing. Both are timed in this process's CPU time (per core), and each
expansion's replay runs right after the expansion itself, so the two see the same machine: on a
shared VM, timing them seconds apart gave ratios from 0.7 to 1.1 for the same code.
"""

from __future__ import annotations

import json
import os
import statistics
import time
from dataclasses import dataclass

import numpy as np

from polish_dist.algorithm import native
from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.algorithm.policy import Policy
from polish_dist.algorithm.search.settings import SearchConfig
from polish_dist.algorithm.segments import run_segment


@dataclass
class SearchBenchResult:
    env: str
    search_env_steps_per_s: float
    physics_env_steps_per_s: float
    ratio: float
    rounds: int
    env_steps: int
    fast_path: bool
    native: bool  # the search's C kernel (else its Python loops)
    ms_per_step: float = float("nan")  # the search's CPU time per expert step taken
    env_steps_per_step: float = float("nan")
    # the rollout leaves alone (search.rollout_steps > 0): their env steps/s, the ratio of
    # their physics to their whole time (the batched policy forwards, observations, rewards)
    rollout_env_steps_per_s: float = float("nan")
    rollout_ratio: float = float("nan")
    rollout_share: float = float("nan")  # of the search's time
    plain_rollouts: bool = False  # the one-by-one reference loop instead of lockstep

    def to_json(self) -> dict:
        return {"env": self.env, "search_env_steps_per_s": self.search_env_steps_per_s,
                "physics_env_steps_per_s": self.physics_env_steps_per_s, "ratio": self.ratio,
                "fast_path": self.fast_path, "native": self.native,
                "ms_per_step": self.ms_per_step, "env_steps_per_step": self.env_steps_per_step,
                "rollout_env_steps_per_s": self.rollout_env_steps_per_s,
                "rollout_ratio": self.rollout_ratio, "rollout_share": self.rollout_share,
                "plain_rollouts": self.plain_rollouts}


class _InterleavedReplay:
    """Wraps ``env.expand``: after each expansion, replays its (parent, actions) as raw physics
    and keeps that CPU time apart, so it can be taken out of the search's own time."""

    def __init__(self, env: SnapshotEnv):
        self.env = env
        self.steps = 0
        self.cpu = 0.0
        self.rollout_steps = 0  # the part of steps / cpu that the leaves' rollouts took
        self.rollout_cpu = 0.0
        self.leaf_cpu = 0.0  # CPU time inside the rollout valuation (its replays included)
        self._expand = env.expand
        self._step_states = env.step_states
        self._step = env.step

    def __enter__(self):
        from polish_dist.algorithm.search import mcts

        def expand(parent, actions):
            children = self._expand(parent, actions)
            began = time.process_time()
            self.steps += replay_physics(self.env, parent.physics, self.env.clip_action(actions))
            self.cpu += time.process_time() - began
            return children

        def step_states(physics, derived, steps, actions, stepped=False):
            children = None if stepped else self._step_states(physics, derived, steps, actions)
            began = time.process_time()
            n = replay_physics(self.env, physics, self.env.clip_action(actions))
            spent = time.process_time() - began
            self.steps += n
            self.cpu += spent
            self.rollout_steps += n
            self.rollout_cpu += spent
            return children

        def step(action):  # the one-by-one reference rollouts step through env.step
            physics = self.env.snapshot().physics  # (~1 us: counted as the search's)
            result = self._step(action)
            step_states(physics[None], None, None, self.env.clip_action(action)[None],
                        stepped=True)
            return result

        def leaf_values(*args, **kwargs):
            began = time.process_time()
            self.env.step = step
            try:
                out = self._leaf_values(*args, **kwargs)
            finally:
                del self.env.step
            self.leaf_cpu += time.process_time() - began
            return out

        self.env.expand = expand
        self.env.step_states = step_states
        self._mcts, self._leaf_values = mcts, mcts.leaf_values
        mcts.leaf_values = leaf_values
        return self

    def __exit__(self, *exc):
        del self.env.expand  # back to the class methods
        del self.env.step_states
        self._mcts.leaf_values = self._leaf_values


def replay_physics(env: SnapshotEnv, physics: np.ndarray, actions: np.ndarray) -> int:
    """The expansion's physics alone (``mj_setState`` + ``frame_skip`` x ``mj_step`` per action,
    in C when the search's kernel is built); returns env steps."""
    env.step_physics_only(physics, actions)
    return len(actions)


def start_states(env: SnapshotEnv, policy, n: int, spacing: int, seed: int):
    """Start states along stochastic policy rollouts, ``spacing`` steps apart."""
    pol = policy.numpy()
    rng = np.random.default_rng(seed)
    starts, episode = [], 0
    while len(starts) < n:
        obs = env.reset(seed=seed + episode)
        episode += 1
        for i in range(env.max_episode_steps):
            if i % spacing == 0:
                starts.append(env.snapshot())
                if len(starts) == n:
                    break
            r = env.step(pol.sample(pol.mean(obs), 1, rng)[0])
            obs = r.obs
            if r.terminated or r.truncated:
                break
    return starts


def bench_search(env_id: str, policy: Policy | None = None, settings: SearchConfig | None = None,
                 segment_length: int = 32, segments: int = 2, rounds: int = 3, seed: int = 0,
                 fast_path: bool = True, use_native: bool = True,
                 plain_rollouts: bool = False) -> SearchBenchResult:
    """``use_native=False`` measures the search's Python loops even where the kernel is built;
    ``plain_rollouts`` the rollout leaves one by one through ``env.step`` (the reference loop)
    instead of in lockstep."""
    from polish_dist.algorithm.search import leaf_rollouts, mcts

    saved = os.environ.get("POLISH_DIST_NATIVE")
    os.environ["POLISH_DIST_NATIVE"] = "1" if use_native else "0"
    if plain_rollouts:
        mcts.leaf_values = leaf_rollouts.plain_leaf_values
    try:
        result = _bench_search(env_id, policy, settings, segment_length, segments, rounds, seed,
                               fast_path)
        result.plain_rollouts = plain_rollouts
        return result
    finally:
        mcts.leaf_values = leaf_rollouts.leaf_values
        if saved is None:
            del os.environ["POLISH_DIST_NATIVE"]
        else:
            os.environ["POLISH_DIST_NATIVE"] = saved


def _bench_search(env_id, policy, settings, segment_length, segments, rounds, seed, fast_path):
    settings = settings or SearchConfig()
    env = SnapshotEnv(env_id, fast_path=fast_path)
    if policy is None:
        policy = Policy.create(env.observation_space, env.action_space, env_id, seed=seed)
    policy.check_fits(env.obs_dim, env.act_dim, env_id)
    numpy_policy = policy.numpy()
    starts = start_states(env, policy, segments, spacing=25, seed=seed)
    # Warm-up: first calls pay for allocations and caches.
    run_segment(starts[0], numpy_policy, 2, settings, seed=seed, env=env)
    search_rates, physics_rates, ratios, total = [], [], [], 0
    per_step, steps_per_step, roll_rates, roll_ratios, roll_shares = [], [], [], [], []
    for r in range(rounds):
        steps = phys_steps = taken = roll_steps = 0
        search_cpu = phys_cpu = roll_cpu = roll_phys = 0.0
        for i, start in enumerate(starts):
            with _InterleavedReplay(env) as replay:
                res = run_segment(start, numpy_policy, segment_length, settings,
                                  seed=seed + 1000 * r + i, env=env)
            steps += res.env_steps
            # The search alone (not the policy's comparison rollouts), minus the replays that
            # ran inside it.
            search_cpu += res.search_cpu_seconds - replay.cpu
            phys_steps += replay.steps
            phys_cpu += replay.cpu
            taken += len(res)
            roll_steps += replay.rollout_steps
            roll_cpu += replay.leaf_cpu - replay.rollout_cpu
            roll_phys += replay.rollout_cpu
        assert phys_steps == steps, (phys_steps, steps)
        search_rates.append(steps / search_cpu)
        physics_rates.append(phys_steps / phys_cpu)
        ratios.append(phys_cpu / search_cpu)
        per_step.append(1e3 * search_cpu / taken)
        steps_per_step.append(steps / taken)
        if roll_steps:
            roll_rates.append(roll_steps / roll_cpu)
            roll_ratios.append(roll_phys / roll_cpu)
            roll_shares.append(roll_cpu / search_cpu)
        total += steps

    def median(x):
        return statistics.median(x) if x else float("nan")

    return SearchBenchResult(env_id, median(search_rates), median(physics_rates),
                             median(ratios), rounds, total, env.fast_model is not None,
                             env.native and native.enabled(), median(per_step),
                             median(steps_per_step), median(roll_rates), median(roll_ratios),
                             median(roll_shares))


def format_result(r: SearchBenchResult) -> str:
    path = "batched fast path" if r.fast_path else "generic gymnasium step"
    path += ", C kernel" if r.native else ", Python loops"
    line = (f"{r.env}: search {r.search_env_steps_per_s:,.0f} env steps/s, physics-only ceiling "
            f"{r.physics_env_steps_per_s:,.0f} env steps/s, ratio {r.ratio:.2f}; "
            f"{r.ms_per_step:.1f} ms and {r.env_steps_per_step:.0f} env steps per step taken "
            f"({path}, median of {r.rounds} rounds, {r.env_steps:,} env steps)")
    if r.rollout_env_steps_per_s == r.rollout_env_steps_per_s:  # not nan: rollout leaves ran
        line += (f"\n  rollout leaves ({'one by one' if r.plain_rollouts else 'lockstep'}): "
                 f"{r.rollout_env_steps_per_s:,.0f} env steps/s, ratio to their physics "
                 f"{r.rollout_ratio:.2f}, {100 * r.rollout_share:.0f}% of the search's time")
    return line


def write_json(results: list[SearchBenchResult], path: str) -> None:
    rows = [r.to_json() for r in results]
    with open(path, "w") as f:
        json.dump(rows[0] if len(rows) == 1 else rows, f, indent=2)
