"""The Ray actors, one per role: thin shells around the plain algorithm (Ray stays at the edges).

- ``MCTSActor`` (an MCTS worker): stateless. Each call carries the start snapshot, the
  published weights (an ObjectRef the driver passes to every call; Ray hands each worker the
  same stored object), t, the search settings and the seed, so any worker, restarted or new,
  gives the same answer. The env and the numpy policy of a weights version are caches.
- ``RolloutActor`` (a rollout worker): rolls out the current policy, streaming each start state
  back the moment the rollout reaches it (a Ray streaming generator), and runs episodes
  (evaluation, validation).
- ``LearnerActor`` (the learner): the algorithm's ``Learner`` behind a Ray handle; fetches the
  finished segments' data while the search goes on.

MCTS and rollout actors import numpy, MuJoCo and gymnasium, not torch (less memory per worker
process); only the learner does. Every actor restarts when it dies (``max_restarts=-1``);
``group.ActorGroup`` and the segment scheduler re-run what a dead one lost.
"""

from __future__ import annotations

import math
import os
import time
import uuid
from pathlib import Path

import ray

from polish_dist.algorithm.envs import make_env
from polish_dist.algorithm.rollout import episodes, iter_rollout, rollout
from polish_dist.algorithm.search.settings import SearchConfig
from polish_dist.algorithm.segments import run_segment
from polish_dist.algorithm.learning.train_stats import TrainStats
from polish_dist.algorithm.weights import PolicyWeights
from polish_dist.config import Config
from polish_dist.distributed.messages import (LearnerRestarted, RolloutSummary, SegmentData,
                                              SegmentJob, SegmentSummary, StartReached,
                                              StartsReached)
from polish_dist.runtime import one_torch_thread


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


class _EnvActor:
    """What MCTS and rollout actors share: an env and the numpy policy of the latest weights."""

    def __init__(self, config: Config):
        self.config = config
        self.env = make_env(config.env)
        self.policies = _PolicyCache()

    def pid(self) -> int:
        return os.getpid()

    def native(self) -> bool:
        """Whether this worker's search runs its C kernel (else its Python loops)."""
        from polish_dist.algorithm import native

        return native.enabled()

    def node_id(self) -> str:
        return ray.get_runtime_context().get_node_id()


def for_this_incarnation(method):
    """A learner call that needs the run's state, called with ``incarnation=`` the one the
    driver knows: a learner Ray restarted since (a stranger) answers ``LearnerRestarted``
    instead of answering from the state it was constructed with; the driver then restores it.
    (Ray reads the wrapper's own signature, which takes ``incarnation``.)"""
    def call(self, *args, incarnation: str | None = None, **kwargs):
        if incarnation is not None and incarnation != self._incarnation:
            return LearnerRestarted()
        return method(self, *args, **kwargs)

    call.__name__, call.__qualname__, call.__doc__ = (method.__name__, method.__qualname__,
                                                      method.__doc__)
    return call


@ray.remote
class MCTSActor(_EnvActor):
    def run_segments(self, jobs: list[SegmentJob], weights: PolicyWeights, t: int,
                     settings: SearchConfig):
        """One or several segments in one call (short segments: a call and an object each
        would cost Ray more than the search). Called with ``num_returns = 2``: the list of
        summaries, which the driver reads, and the list of full results, one object the
        learner reads. Same results as one call per segment."""
        summaries, results = [], []
        policy = self.policies.get(weights)
        for job in jobs:
            received = time.time()
            result = run_segment(job.start, policy, t, settings, job.seed, env=self.env)
            result.key = tuple(job.key)
            summaries.append(SegmentSummary.of(result, job.key, received))
            results.append(result)
        return summaries, results

    def warm_up(self, start, weights: PolicyWeights, settings: SearchConfig) -> None:
        """A one-step search, so that the run's first calls don't pay for building the numpy
        policy and the search's buffers."""
        run_segment(start, self.policies.get(weights), 1, settings, 0, env=self.env)


@ray.remote
class RolloutActor(_EnvActor):
    def rollout_stream(self, weights: PolicyWeights, t: int, seed: int,
                       interval_s: float = 0.0):
        """A streaming generator: ``StartsReached`` as the rollout reaches start states, then
        the ``RolloutSummary``. A start state goes out at once unless the last item went out
        less than ``interval_s`` ago; then it waits for the next start state, or the end
        (short segments' start states come every step or few, faster than Ray streams items:
        ~0.5 ms an item here; one every 5 ms keeps that to a tenth of the rollout)."""
        gen = iter_rollout(self.env, self.policies.get(weights), t, seed)
        pending, flushed = [], -math.inf
        while True:
            try:
                index, snap = next(gen)
            except StopIteration as stop:
                if pending:
                    yield StartsReached(tuple(pending))
                yield RolloutSummary.of(stop.value, weights.version)
                return
            pending.append(StartReached(index, snap))
            now = time.perf_counter()
            if now - flushed >= interval_s:
                yield StartsReached(tuple(pending))
                pending, flushed = [], now

    def rollout(self, weights: PolicyWeights, t: int, seed: int):
        """The whole rollout at once (the non-pipelined driver): (start states, summary)."""
        traj = rollout(self.env, self.policies.get(weights), t, seed)
        return traj.starts, RolloutSummary.of(traj, weights.version)

    def episodes(self, weights: PolicyWeights, count: int, seed: int,
                 deterministic: bool) -> list[tuple[float, int]]:
        """(return, length) per episode: evaluation and validation."""
        return episodes(self.env, self.policies.get(weights), count, seed, deterministic)


@ray.remote
class LearnerActor:
    def __init__(self, config: Config, checkpoints: str | None = None):
        """``checkpoints``: the run's checkpoint directory; the learner starts from its newest
        checkpoint if it holds one (a resumed run, or a learner Ray restarted), else from the
        run's initial policy. Read from disk here rather than passed in: Ray keeps a large
        constructor argument in the object store, where a restart may no longer find it."""
        one_torch_thread()
        from polish_dist.algorithm.learning.make import make_learner
        from polish_dist.checkpoint import latest_checkpoint
        from polish_dist.run_dir import checkpoint_state

        self.config = config
        ckpt = latest_checkpoint(checkpoints) if checkpoints is not None else None
        files = checkpoint_state(ckpt)[0] if ckpt is not None else None
        self.learner = make_learner(config, make_env(config.env), files)
        self._prefetched: dict[str, list] = {}  # data object id -> its segments, until training
        # A learner Ray restarted between two calls answers the next one from the state it
        # was constructed with, not the run's: calls that depend on the state carry the
        # incarnation the driver knows, and a stranger answers LearnerRestarted instead.
        self._incarnation = uuid.uuid4().hex

    def pid(self) -> int:
        return os.getpid()

    def incarnation(self) -> str:
        return self._incarnation

    def restore(self, files: dict) -> str:
        """Put a checkpoint's state back; returns the incarnation that now holds it."""
        self.learner.restore(files)
        return self._incarnation

    @for_this_incarnation
    def get_weights(self) -> PolicyWeights:
        return self.learner.get_weights()

    @for_this_incarnation
    def get_candidate_weights(self) -> PolicyWeights:
        """The last trained weights, kept or undone (``algo.rollout_policy: candidate``)."""
        return self.learner.candidate_weights()

    def prefetch(self, refs: list) -> None:
        """Called as calls finish, with their data objects, so that the data travels to the
        learner while the search goes on rather than all at once after it. An object that
        can't be fetched is left to ``train``, which fetches it again and reports the error
        there."""
        timeout = self.config.fault_tolerance.call_timeout_s
        try:
            self._prefetched.update(zip((r.hex() for r in refs), ray.get(refs, timeout=timeout)))
        except ray.exceptions.RayError:
            for ref in refs:  # keep what can be had
                try:
                    self._prefetched[ref.hex()] = ray.get(ref, timeout=timeout)
                except ray.exceptions.RayError:
                    pass

    @for_this_incarnation
    def train(self, data: list[SegmentData], iteration: int, trajectories=None) -> TrainStats:
        # What wasn't prefetched (a restarted learner has nothing) comes straight from the
        # object stores; stale entries (duplicates, an abandoned iteration) are dropped.
        try:
            missing = {d.ref.hex(): d.ref for d in data if d.ref.hex() not in self._prefetched}
            timeout = self.config.fault_tolerance.call_timeout_s
            self._prefetched.update(zip(missing, ray.get(list(missing.values()),
                                                         timeout=timeout)))
            segments = [self._prefetched[d.ref.hex()][d.index] for d in data]
        finally:
            self._prefetched.clear()
        began = time.perf_counter()
        stats = self.learner.train(segments, iteration, trajectories)
        # the driver counts the rest of the call's wall-clock as the hand-off
        stats.compute_s = time.perf_counter() - began
        return stats

    @for_this_incarnation
    def revert(self) -> None:
        self.learner.revert()

    @for_this_incarnation
    def state_files(self) -> dict:
        return self.learner.state_files()


# ---------------------------------------------------------------------- starting them
RESTARTS = {"max_restarts": -1, "max_task_retries": 0}


def mcts_worker_cpus(config: Config, workers: int) -> float:
    """One CPU per MCTS worker; on a local instance with more workers than CPUs they share
    (on a cluster the autoscaler adds nodes instead)."""
    from polish_dist.distributed.cluster import on_cluster

    cpus = ray.cluster_resources().get("CPU", 1.0)
    if on_cluster(config.run.address) or workers <= cpus:
        return 1.0
    return cpus / workers


def mcts_actors(config: Config, workers: int, cpus: float | None = None) -> list:
    """The MCTS workers (not waited for)."""
    cpus = mcts_worker_cpus(config, workers) if cpus is None else cpus
    return [MCTSActor.options(num_cpus=cpus, **RESTARTS).remote(config) for _ in range(workers)]


def _on_driver_node():
    """Place an actor beside the driver (the head node of a cluster, which holds the run's
    state and is not preemptible), wherever the MCTS workers come and go. Not a soft
    preference: a head with no CPUs to spare spills soft-placed actors onto worker nodes,
    which are the ones that go away."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    return NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)


def rollout_actors(config: Config, workers: int) -> list:
    # Rollouts run while the MCTS workers wait for them (or briefly beside them, when
    # pipelined), so they don't reserve CPUs of their own; nor does the learner.
    return [RolloutActor.options(num_cpus=0, scheduling_strategy=_on_driver_node(),
                                 **RESTARTS).remote(config) for _ in range(workers)]


def learner_actor(config: Config, checkpoints=None):
    """The learner, on the driver's node (``checkpoints``: the run's checkpoint directory,
    read there)."""
    checkpoints = None if checkpoints is None else str(Path(checkpoints).resolve())
    return LearnerActor.options(num_cpus=0, max_restarts=-1,
                                scheduling_strategy=_on_driver_node()).remote(config, checkpoints)
