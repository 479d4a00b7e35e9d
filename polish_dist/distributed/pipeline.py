"""The segment pipeline: rollouts stream start states, each start's segment goes to an MCTS
worker the moment it exists, finished segments' data moves to the learner behind the search.
One event loop over the rollout streams and the segment calls (``ray.wait``), for the driver's
iterations and for the studies' search-only jobs alike.

It reports progress as typed events (``RolloutsSubmitted``, ``Progress``) to whoever asks, and
returns what it collected; the telemetry module turns that into the iteration's metrics.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import ray

from polish_dist.config import Config
from polish_dist.distributed.group import ActorGroup, raise_if_code_error
from polish_dist.distributed.messages import RolloutSummary, StartsReached
from polish_dist.distributed.scheduler import (SchedulerStats, SegmentOutcome, SegmentScheduler,
                                               SegmentTask)
from polish_dist.algorithm.schedule import rollout_seed, segment_seed

# Segment calls in flight per MCTS worker: one running and one queued behind it, so a worker
# never waits on the driver between two calls.
MAX_IN_FLIGHT_PER_WORKER = 2


@dataclass(frozen=True)
class PhaseStarted:
    """A moment of the iteration named in ``callbacks.PHASES``: "rollouts" (before the
    rollouts go out), "search" (the first segment call is out), "fetch" (the first finished
    calls' data is on its way to the learner)."""

    iteration: int
    phase: str


@dataclass(frozen=True)
class RolloutsSubmitted:
    iteration: int


@dataclass(frozen=True)
class Progress:
    iteration: int
    done: int  # segments finished
    known: int  # segments whose start state exists so far
    rollouts_done: int
    rollouts: int
    elapsed: float  # since the search began


@dataclass
class Collected:
    """One iteration's rollouts and searched segments (in key order), with the phase's timing."""

    trajectories: dict[int, RolloutSummary]
    outcomes: list[SegmentOutcome]
    stats: SchedulerStats
    began: float
    search_began: float
    rollouts_done_at: float | None
    search_done: float
    driver_busy_s: float  # the search phase less the driver's waits on Ray


class SegmentPipeline:
    def __init__(self, config: Config, mcts: ActorGroup, rollout: ActorGroup | None = None,
                 learner=None):
        self.config = config
        self.mcts = mcts
        self.rollout = rollout
        self.learner = learner  # a LearnerClient to prefetch to (None: the data stays put)
        self.scheduler: SegmentScheduler | None = None  # the current job's

    def _scheduler(self, weights_ref, t: int) -> SegmentScheduler:
        f = self.config.fault_tolerance
        self.scheduler = SegmentScheduler(self.mcts.actors, weights_ref, t, self.config.search,
                                          MAX_IN_FLIGHT_PER_WORKER * len(self.mcts),
                                          f.segment_timeout_s, f.max_retries,
                                          batch=self.config.scheduling.segment_batch,
                                          group=self.mcts)
        return self.scheduler

    # ------------------------------------------------------------------ a training iteration
    def collect(self, weights_ref, iteration: int, on_event=None) -> Collected:
        """Roll out ``algo.rollouts`` trajectories with ``weights_ref`` and search every start
        state's segment; returns when the last segment is back."""
        c = self.config
        t, n = c.algo.segment_length, c.algo.rollouts
        emit = on_event or (lambda event: None)
        began = time.perf_counter()
        sched = self._scheduler(weights_ref, t)
        seeds = [rollout_seed(c.run.seed, iteration, j) for j in range(n)]
        trajectories: dict[int, RolloutSummary] = {}
        rollouts_done_at = None

        def task(j: int, index: int, snap) -> SegmentTask:
            return SegmentTask((iteration, j, index), snap,
                               segment_seed(c.run.seed, iteration, j, index))

        streams: dict = {}  # streaming generator -> trajectory index

        def stream(j: int, worker: int) -> None:
            actor = self.rollout[worker % len(self.rollout)]
            streams[actor.rollout_stream.remote(weights_ref, t, seeds[j],
                                                c.scheduling.stream_interval_s)] = j

        emit(PhaseStarted(iteration, "rollouts"))
        if c.scheduling.pipeline:
            for j in range(n):
                stream(j, j)
        else:
            results = self.rollout.call_all("rollout", [(weights_ref, t, s) for s in seeds],
                                            where=f"rollouts of iteration {iteration}")
            for j, (starts, summary) in enumerate(results):
                trajectories[j] = summary
                sched.add(*(task(j, index, snap) for index, snap in enumerate(starts)))
            rollouts_done_at = time.perf_counter()
        emit(RolloutsSubmitted(iteration))
        search_began = time.perf_counter()
        waited = 0.0  # in ray.wait: the rest of the search phase the driver was busy
        to_prefetch, flushed_at = {}, search_began  # data objects not yet sent to the learner
        phases = {"search": False, "fetch": False}  # each said once

        def phase(name: str) -> None:
            if not phases[name]:
                phases[name] = True
                emit(PhaseStarted(iteration, name))

        while streams or sched.pending:
            if sched.calls:
                phase("search")
            wait_on = list(streams) + sched.refs()
            if not wait_on:  # everything queued is backing off while a worker restarts
                time.sleep(0.1)
                sched.tick()
                continue
            wait_began = time.perf_counter()
            ready, _ = ray.wait(wait_on, num_returns=1, timeout=1.0)
            waited += time.perf_counter() - wait_began
            for ref in ready:
                if ref not in streams:
                    for o in sched.handle_ready([ref]):  # one data object per call
                        to_prefetch.setdefault(o.data.ref.hex(), o.data.ref)
                    continue
                j = streams[ref]
                try:
                    item = ray.get(next(ref), timeout=c.fault_tolerance.call_timeout_s)
                except StopIteration:
                    del streams[ref]
                    continue
                except ray.exceptions.RayError as exc:
                    where = f"rollout {j} of iteration {iteration}"
                    raise_if_code_error(exc, where)
                    # The rollout worker died: roll out the same trajectory again (same seed,
                    # same start states; segments already handed out are kept), elsewhere.
                    self.rollout.failed((iteration, j), where, exc, "rolling it out again")
                    del streams[ref]
                    self.rollout.until_alive((j + 1) % len(self.rollout))
                    stream(j, j + 1)
                    continue
                if isinstance(item, StartsReached):
                    sched.add(*(task(j, s.index, s.snapshot) for s in item.starts))
                else:
                    trajectories[j] = item
                    if len(trajectories) == n:
                        rollouts_done_at = time.perf_counter()
            # the finished calls' data moves to the learner now, behind the search, several
            # objects a call (at t = 1 there are thousands of segments: a call each would cost
            # more than it hides)
            if self.learner is not None and to_prefetch and (
                    len(to_prefetch) >= 32 or not sched.pending
                    or time.perf_counter() - flushed_at > 0.05):
                self.learner.prefetch(list(to_prefetch.values()))
                to_prefetch, flushed_at = {}, time.perf_counter()
                phase("fetch")
            sched.tick()
            emit(Progress(iteration, len(sched.done), len(sched.expected), len(trajectories), n,
                          time.perf_counter() - search_began))
        outcomes = [sched.done[k] for k in sorted(sched.done)]
        search_done = time.perf_counter()
        return Collected(trajectories, outcomes, sched.stats, began, search_began,
                         rollouts_done_at, search_done, search_done - search_began - waited)

    # ------------------------------------------------------------------ search only
    def search(self, weights_ref, tasks: list[SegmentTask], t: int, on_event=None
               ) -> tuple[list[SegmentOutcome], float]:
        """Every task's segment on the MCTS workers (Figure 3, benchmarks); the outcomes in
        key order and the wall-clock from the first submission to the last result."""
        emit = on_event or (lambda event: None)
        sched = self._scheduler(weights_ref, t)
        began = time.perf_counter()
        sched.add(*tasks)
        while sched.pending:
            refs = sched.refs()
            if refs:
                ready, _ = ray.wait(refs, num_returns=1, timeout=1.0)
                sched.handle_ready(ready)
            else:
                time.sleep(0.1)  # queued tasks backing off while a worker restarts
            sched.tick()
            emit(Progress(0, len(sched.done), len(sched.expected), 0, 0,
                          time.perf_counter() - began))
        return [sched.done[k] for k in sorted(sched.done)], time.perf_counter() - began
