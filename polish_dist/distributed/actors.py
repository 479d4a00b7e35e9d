"""The Ray actors: thin shells around the plain modules (Ray stays at the edges).

MCTS and rollout workers import numpy, MuJoCo and gymnasium but not torch (less memory per
worker process); only the learner does.

- ``MCTSWorker``: stateless. Each call carries the start snapshot, the published weights (an
  ObjectRef the driver passes to every call; Ray hands each worker the same stored object), t,
  the search settings and the seed, so any worker, restarted or new, gives the same answer. The
  env and the numpy policy built from a weights version are caches, not state.
- ``RolloutWorker``: rolls out the current policy and evaluates it. Start states are streamed
  back as the rollout reaches them (a Ray streaming generator), so searches can begin early.
- ``LearnerActor``: the ``Learner`` behind a Ray handle.
"""

from __future__ import annotations

import dataclasses
import os
import time

import ray

from polish_dist.config import Config
from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.algorithm.rollout import evaluate, iter_rollout, rollout
from polish_dist.algorithm.search.settings import SearchSettings
from polish_dist.algorithm.segments import SegmentResult, run_segment
from polish_dist.algorithm.weights import PolicyWeights


def _one_torch_thread() -> None:
    # One torch thread in the learner: measured 2.6x faster than torch's default on 2 cores.
    # (MCTS and rollout workers run numpy only; Ray gives them OMP_NUM_THREADS=1.)
    import torch

    torch.set_num_threads(1)


def make_env(config: Config) -> SnapshotEnv:
    if config.run.emulate_step_s is not None:
        from polish_dist.algorithm.envs.emulated import EmulatedEnv

        return EmulatedEnv(config.env.id, config.env.kwargs, config.env.max_episode_steps,
                           step_seconds=config.run.emulate_step_s)
    return SnapshotEnv(config.env.id, config.env.kwargs, config.env.max_episode_steps)


class _PolicyCache:
    """The numpy policy of the latest weights version seen (a pure function of the weights)."""

    def __init__(self):
        self._version = None
        self._policy = None

    def get(self, weights: PolicyWeights):
        if weights.version != self._version or self._policy is None:
            self._policy = weights.numpy_policy()
            self._version = weights.version
        return self._policy


class _EnvWorker:
    """What MCTS and rollout workers share: an env and the numpy policy of the latest weights."""

    def __init__(self, config: Config):
        self.config = config
        self.env = make_env(config)
        self.policies = _PolicyCache()

    def pid(self) -> int:
        return os.getpid()

    def node_id(self) -> str:
        return ray.get_runtime_context().get_node_id()


@ray.remote
class MCTSWorker(_EnvWorker):
    def run_segment(self, start, weights: PolicyWeights, t: int, settings: SearchSettings,
                    seed: int, key: tuple):
        """Returns (summary, data): the driver reads the small summary; the learner the data."""
        received = time.time()
        policy = self.policies.get(weights)
        result: SegmentResult = run_segment(start, policy, t, settings, seed, env=self.env)
        result.key = tuple(key)
        summary = {"key": tuple(key), "steps": len(result), "search_return": result.search_return,
                   "policy_return": result.policy_return,
                   "policy_mean_return": result.policy_mean_return, "kl": result.kl,
                   "segment_advantage": result.segment_advantage,
                   "env_steps": result.env_steps, "seconds": result.seconds,
                   "search_seconds": result.search_seconds, "received": received,
                   "finished": time.time(), "pid": os.getpid()}
        return summary, result


def rollout_summary(traj) -> dict:
    """What the driver keeps of a rollout: its numbers, and the trajectory without its start
    states (the learner's value and PPO rows)."""
    return {"return": traj.episode_return, "length": traj.length,
            "terminated": traj.terminated, "seconds": traj.seconds,
            "start_times": traj.start_times, "data": dataclasses.replace(traj, starts=[])}


@ray.remote
class RolloutWorker(_EnvWorker):
    def rollout_stream(self, weights: PolicyWeights, t: int, seed: int):
        """A streaming generator: ("start", index, snapshot) as the rollout reaches each start
        state, then ("done", summary)."""
        gen = iter_rollout(self.env, self.policies.get(weights), t, seed)
        while True:
            try:
                index, snap = next(gen)
            except StopIteration as stop:
                traj = stop.value
                yield ("done", rollout_summary(traj))
                return
            yield ("start", index, snap)

    def rollout(self, weights: PolicyWeights, t: int, seed: int):
        """The whole rollout at once (the non-pipelined driver): (start states, summary)."""
        traj = rollout(self.env, self.policies.get(weights), t, seed)
        return traj.starts, rollout_summary(traj)

    def evaluate(self, weights: PolicyWeights, episodes: int, seed: int, deterministic: bool):
        return evaluate(self.env, self.policies.get(weights), episodes, seed, deterministic)


@ray.remote
class LearnerActor:
    def __init__(self, config: Config, policy_zip: bytes | None = None,
                 vecnormalize: bytes | None = None):
        _one_torch_thread()
        from polish_dist.algorithm.learning.learner import Learner, initial_policy

        self.config = config
        env = make_env(config)
        if policy_zip is not None:  # resuming: the checkpoint's policy, statistics included
            policy = _policy_from_bytes(policy_zip, vecnormalize)
            policy.check_fits(env.obs_dim, env.act_dim, env.env_id)
        else:
            policy = initial_policy(config, env)
        self.learner = Learner(config, policy)
        self._prefetched: dict[str, object] = {}  # data ref id -> segment, until training

    def pid(self) -> int:
        return os.getpid()

    def restore(self, files: dict) -> int:
        self.learner.restore(files)
        return self.learner.version

    def publish(self) -> PolicyWeights:
        return self.learner.publish()

    def prefetch(self, data_refs: list) -> None:
        """Called as segments finish, so their data travels to the learner while the search
        goes on rather than all at once after it. A ref that can't be fetched is left to
        ``train``, which fetches it again and reports the error there."""
        timeout = self.config.run.call_timeout_s
        try:
            self._prefetched.update(zip((r.hex() for r in data_refs),
                                        ray.get(data_refs, timeout=timeout)))
        except ray.exceptions.RayError:
            for ref in data_refs:  # keep what can be had
                try:
                    self._prefetched[ref.hex()] = ray.get(ref, timeout=timeout)
                except ray.exceptions.RayError:
                    pass

    def train(self, data_refs: list, iteration: int, trajectories=None) -> dict:
        # What wasn't prefetched (a restarted learner has nothing) comes straight from the
        # object stores; stale entries (duplicates, an abandoned iteration) are dropped.
        try:
            missing = [r for r in data_refs if r.hex() not in self._prefetched]
            self._prefetched.update(zip((r.hex() for r in missing),
                                        ray.get(missing, timeout=self.config.run.call_timeout_s)))
            segments = [self._prefetched[r.hex()] for r in data_refs]
        finally:
            self._prefetched.clear()
        began = time.perf_counter()
        stats = self.learner.train(segments, iteration, trajectories)
        # the driver counts the rest of the call's wall-clock as the hand-off
        stats["compute_s"] = time.perf_counter() - began
        return stats

    def state_files(self) -> dict:
        return self.learner.state_files()

    def revert(self) -> None:
        self.learner.revert()


def _policy_from_bytes(policy_zip: bytes, vecnormalize: bytes | None):
    """A ``Policy`` from a checkpoint's files (torch is imported only here, in the learner)."""
    import tempfile
    from pathlib import Path

    from polish_dist.algorithm.policy import Policy, vecnormalize_path

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "policy.zip"
        path.write_bytes(policy_zip)
        if vecnormalize is not None:
            vecnormalize_path(path).write_bytes(vecnormalize)
        return Policy.load_sb3(path)
