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

    def to_json(self) -> dict:
        return {"env": self.env, "search_env_steps_per_s": self.search_env_steps_per_s,
                "physics_env_steps_per_s": self.physics_env_steps_per_s, "ratio": self.ratio,
                "fast_path": self.fast_path, "native": self.native}


class _InterleavedReplay:
    """Wraps ``env.expand``: after each expansion, replays its (parent, actions) as raw physics
    and keeps that CPU time apart, so it can be taken out of the search's own time."""

    def __init__(self, env: SnapshotEnv):
        self.env = env
        self.steps = 0
        self.cpu = 0.0
        self._expand = env.expand

    def __enter__(self):
        def expand(parent, actions):
            children = self._expand(parent, actions)
            began = time.process_time()
            self.steps += replay_physics(self.env, parent.physics, self.env.clip_action(actions))
            self.cpu += time.process_time() - began
            return children

        self.env.expand = expand
        return self

    def __exit__(self, *exc):
        del self.env.expand  # back to the class method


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
                 fast_path: bool = True, use_native: bool = True) -> SearchBenchResult:
    """``use_native=False`` measures the search's Python loops even where the kernel is built."""
    saved = os.environ.get("POLISH_DIST_NATIVE")
    os.environ["POLISH_DIST_NATIVE"] = "1" if use_native else "0"
    try:
        return _bench_search(env_id, policy, settings, segment_length, segments, rounds, seed,
                             fast_path)
    finally:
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
    for r in range(rounds):
        steps = phys_steps = 0
        search_cpu = phys_cpu = 0.0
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
        assert phys_steps == steps, (phys_steps, steps)
        search_rates.append(steps / search_cpu)
        physics_rates.append(phys_steps / phys_cpu)
        ratios.append(phys_cpu / search_cpu)
        total += steps
    return SearchBenchResult(env_id, statistics.median(search_rates),
                             statistics.median(physics_rates), statistics.median(ratios),
                             rounds, total, env.fast_model is not None,
                             env.native and native.enabled())


def format_result(r: SearchBenchResult) -> str:
    path = "batched fast path" if r.fast_path else "generic gymnasium step"
    path += ", C kernel" if r.native else ", Python loops"
    return (f"{r.env}: search {r.search_env_steps_per_s:,.0f} env steps/s, physics-only ceiling "
            f"{r.physics_env_steps_per_s:,.0f} env steps/s, ratio {r.ratio:.2f} "
            f"({path}, median of {r.rounds} rounds, {r.env_steps:,} env steps)")


def write_json(results: list[SearchBenchResult], path: str) -> None:
    rows = [r.to_json() for r in results]
    with open(path, "w") as f:
        json.dump(rows[0] if len(rows) == 1 else rows, f, indent=2)
