"""Algorithm 1 in one process, without Ray: the reference the distributed run must equal.

    for each iteration:
        roll out the policy (n trajectories, horizon T)       # Algorithm 1, line 3
        cut each into start states every t steps               # lines 6-9
        run the MCTS expert t steps from each start            # lines 10-14 (parallel on Ray)
        train the policy on the search's data                  # line 15
        evaluate the new policy's mean action

Every seed comes from the same ``derive_seed`` calls as in the driver, segments reach the learner
in key order, so this loop and ``polish-dist run`` with any number of workers produce the same
weights (tests/test_run.py). It is also the cheapest way to study a setting on 2 cores.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from polish_dist.config import Config
from polish_dist.algorithm.envs import make_env
from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.algorithm.learning.learner import Learner, initial_policy
from polish_dist.algorithm.rollout import episode_returns, episodes, rollout
from polish_dist.algorithm.validation import initial_bar, validate
from polish_dist.metrics import env_step_counts, initial_row, validation_row
from polish_dist.seeds import derive_seed
from polish_dist.algorithm.segments import run_segment


@dataclass
class ReferenceRun:
    config: Config
    learner: Learner
    history: list[dict] = field(default_factory=list)


def iteration_row(it: int, trajectories, segments, stats: dict, ev: list[float]) -> dict:
    """The numbers one iteration is judged by (the same names as the driver's metrics)."""
    search = np.array([s.search_return for s in segments])
    sampled = np.array([s.policy_return for s in segments])
    mean_action = np.array([s.policy_mean_return for s in segments])
    row = {
        "iteration": it,
        "eval/return_mean": float(np.mean(ev)) if ev else float("nan"),
        "eval/return_std": float(np.std(ev)) if ev else float("nan"),
        "rollout/return_mean": float(np.mean([t.episode_return for t in trajectories])),
        "rollout/length_mean": float(np.mean([t.length for t in trajectories])),
        "search/segments": len(segments),
        "search/improvement_mean": float((search - sampled).mean()),
        "search/improvement_over_mean_action": float((search - mean_action).mean()),
        "search/improvement_over_mean_action_pct": float(
            100 * (search - mean_action).sum() / max(abs(mean_action).sum(), 1e-9)),
        "search/kl_mean": float(np.mean([s.kl for s in segments])),
        "search/segment_advantage_mean": float(np.mean([s.segment_advantage for s in segments])),
        "search/segments_better": float(np.mean([s.segment_advantage > 0 for s in segments])),
        # the guard: the share of segments whose search it kept, and their return-to-go
        # over the mean action's (nan when it is off)
        "search/accepted_share": float(np.mean([s.accepted for s in segments])),
        "search/return_to_go_gain": float(np.mean([s.return_to_go - s.policy_return_to_go
                                                   for s in segments])),
        "search/env_steps": int(sum(s.env_steps for s in segments)),
        "search/guard_env_steps": int(sum(s.guard_env_steps for s in segments)),
    }
    row.update({f"train/{k}": v for k, v in stats.items()})
    return row


def iteration_segments(config: Config, env: SnapshotEnv, np_policy, it: int):
    """Iteration ``it``'s rollouts and the search from each of their start states, seeded as
    the driver seeds them, the segments in key order."""
    c = config
    t = c.algo.segment_length
    trajectories = [rollout(env, np_policy, t, derive_seed(c.run.seed, "rollout", it, j))
                    for j in range(c.algo.rollouts)]
    segments = []
    for j, traj in enumerate(trajectories):
        for index, start in enumerate(traj.starts):
            seg = run_segment(start, np_policy, t, c.search,
                              derive_seed(c.run.seed, "segment", it, j, index), env=env)
            seg.key = (it, j, index)
            segments.append(seg)
    return trajectories, segments


def run_reference(config: Config, iterations: int | None = None, log=None,
                  env: SnapshotEnv | None = None) -> ReferenceRun:
    """Run ``iterations`` (default ``algo.iterations``) of POLISH in this process."""
    c = config
    env = env or make_env(c.env)
    policy = initial_policy(c, env)
    learner = Learner(c, policy)
    run = ReferenceRun(c, learner)

    def run_episodes(np_policy, count, seed):
        return episodes(env, np_policy, count, seed, True)

    ev = episode_returns(env, policy.numpy(), c.eval.episodes, c.eval.seed,
                  c.eval.deterministic) if c.eval.episodes else []
    bar, steps = initial_bar(c.algo.validation, run_episodes, policy.numpy(),
                             c.algo.validation_episodes, c.algo.validation_seed)
    ev = (float(np.mean(ev)), float(np.std(ev))) if ev else (float("nan"), float("nan"))
    run.history.append(initial_row(ev, bar, steps))
    if log:
        log(run.history[-1])
    for it in range(1, (iterations or c.algo.iterations) + 1):
        began = time.perf_counter()
        np_policy = learner.get_weights().numpy_policy()
        trajectories, segments = iteration_segments(c, env, np_policy, it)
        stats = learner.train(segments, it, trajectories)
        verdict = None
        if c.algo.validation_episodes:
            verdict = validate(c.algo.validation, run_episodes,
                               learner.get_weights().numpy_policy(), np_policy,
                               c.algo.validation_episodes, c.algo.validation_seed, it, bar,
                               c.algo.validation_z)
            bar = verdict.bar
            if not verdict.kept:
                learner.revert()
        ev = []
        if c.eval.episodes and (it % c.eval.every == 0 or it == c.algo.iterations):
            ev = episode_returns(env, learner.get_weights().numpy_policy(), c.eval.episodes,
                          c.eval.seed, c.eval.deterministic)
        row = iteration_row(it, trajectories, segments, stats, ev)
        row.update(validation_row(verdict))
        row.update(env_step_counts(
            run.history[-1], sum(tr.length for tr in trajectories), row["env_steps/validation"],
            sum(s.env_steps + s.guard_env_steps for s in segments)))
        row["time/iteration_s"] = time.perf_counter() - began
        run.history.append(row)
        if log:
            log(row)
    return run
