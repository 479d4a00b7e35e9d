"""Algorithm 1 in one process, without Ray: the reference the distributed run must equal.

    for each iteration:
        roll out the policy (n trajectories, horizon T)       # Algorithm 1, line 3
        cut each into start states every t steps               # lines 6-9
        run the MCTS expert t steps from each start            # lines 10-14 (parallel on Ray)
        train the policy on the search's data                  # line 15
        evaluate the new policy's mean action

Every seed and the evaluation cadence come from ``algorithm/schedule.py``, as in the driver;
segments reach the learner in key order, so this loop and ``polish-dist run`` with any number
of workers produce the same weights (tests/test_run.py). It is also the cheapest way to study a setting on 2 cores.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from polish_dist import metric_keys as mk
from polish_dist.algorithm.envs import make_env
from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.algorithm.learning.learner import Learner, run_policy
from polish_dist.algorithm.learning.make import learner_for
from polish_dist.algorithm.learning.residual_learner import ResidualLearner
from polish_dist.algorithm.schedule import evaluates, rollout_seed, segment_seed
from polish_dist.algorithm.rollout import episode_returns, episodes, rollout
from polish_dist.algorithm.segments import run_segment
from polish_dist.algorithm.validation import initial_bar, validate
from polish_dist.config import Config
from polish_dist.metrics import initial_row, iteration_metrics


@dataclass
class ReferenceRun:
    config: Config
    learner: Learner | ResidualLearner
    history: list[dict] = field(default_factory=list)


def iteration_segments(config: Config, env: SnapshotEnv, np_policy, it: int,
                       rolling_out=None):
    """Iteration ``it``'s rollouts (of ``rolling_out``, by default ``np_policy``) and the
    search around ``np_policy`` from each of their start states, seeded as the driver seeds
    them, the segments in key order."""
    c = config
    t = c.algo.segment_length
    trajectories = [rollout(env, rolling_out or np_policy, t, rollout_seed(c.run.seed, it, j))
                    for j in range(c.algo.rollouts)]
    segments = []
    for j, traj in enumerate(trajectories):
        for index, start in enumerate(traj.starts):
            seg = run_segment(start, np_policy, t, c.search,
                              segment_seed(c.run.seed, it, j, index), env=env)
            seg.key = (it, j, index)
            segments.append(seg)
    return trajectories, segments


def run_reference(config: Config, iterations: int | None = None, log=None,
                  env: SnapshotEnv | None = None) -> ReferenceRun:
    """Run ``iterations`` (default ``algo.iterations``) of POLISH in this process."""
    c = config
    env = env or make_env(c.env)
    policy = run_policy(c.policy, env, c.run.seed)
    learner = learner_for(c, policy)
    run = ReferenceRun(c, learner)

    def run_episodes(np_policy, count, seed):
        return episodes(env, np_policy, count, seed, True)

    ev = episode_returns(env, policy.numpy(), c.eval.episodes, c.eval.seed) \
        if c.eval.episodes else []
    bar, steps = initial_bar(c.validation.mode, run_episodes, policy.numpy(),
                             c.validation.episodes, c.validation.first_seed(c.run.seed))
    ev = (float(np.mean(ev)), float(np.std(ev))) if ev else (float("nan"), float("nan"))
    run.history.append(initial_row(ev, bar, steps))
    if log:
        log(run.history[-1])
    for it in range(1, (iterations or c.algo.iterations) + 1):
        began = time.perf_counter()
        in_use = learner.get_weights()
        np_policy = in_use.numpy_policy()  # the policy in use: it searches
        rolled = learner.candidate_weights() if c.algo.rollout_policy == "candidate" else in_use
        trajectories, segments = iteration_segments(
            c, env, np_policy, it, np_policy if rolled is in_use else rolled.numpy_policy())
        stats = learner.train(segments, it, trajectories)
        verdict = None
        if c.validation.episodes and not stats.unchanged:
            verdict = validate(c.validation.mode, run_episodes,
                               learner.get_weights().numpy_policy(), np_policy,
                               c.validation.episodes, c.validation.first_seed(c.run.seed),
                               it, bar,
                               c.validation.z, c.validation.confirm_episodes)
            bar = verdict.bar
            if not verdict.kept:
                learner.revert()
        ev = []
        if c.eval.episodes and evaluates(it, c.eval.every, c.algo.iterations):
            ev = episode_returns(env, learner.get_weights().numpy_policy(), c.eval.episodes,
                                 c.eval.seed)
        ev = (float(np.mean(ev)), float(np.std(ev))) if ev else (float("nan"), float("nan"))
        row = iteration_metrics(it, trajectories, segments, stats, ev, verdict, run.history[-1],
                                rolled.version)
        row[mk.TIME_ITERATION_S] = time.perf_counter() - began
        run.history.append(row)
        if log:
            log(row)
    return run
