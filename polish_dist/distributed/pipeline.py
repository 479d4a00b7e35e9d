"""The segment pipeline: rollouts stream start states, each start's segment goes to an MCTS
worker the moment it exists, finished segments' data moves to the learner behind the search.
One event loop over the rollout streams and the segment calls (``ray.wait``), for the driver's
iterations and for the studies' search-only jobs alike.

It reports progress as typed events (``RolloutsSubmitted``, ``Progress``) to whoever asks, and
returns what it collected; the telemetry module turns that into the iteration's metrics.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import ray

from polish_dist.algorithm.schedule import rollout_seed, segment_seed
from polish_dist.config import Config
from polish_dist.distributed.group import ActorGroup
from polish_dist.distributed.messages import RolloutSummary, StartReached, StartsReached
from polish_dist.distributed.scheduler import (SchedulerStats, SegmentOutcome, SegmentScheduler,
                                               SegmentTask)

# Segment calls in flight per MCTS worker: one running and one queued behind it, so a worker
# never waits on the driver between two calls.
MAX_IN_FLIGHT_PER_WORKER = 2
# Finished calls' data moves to the learner behind the search, several objects a message (at
# t = 1 there are thousands of segments: a message each would cost more than it hides): when
# this many wait, or the oldest has waited this long, or the search is done.
PREFETCH_OBJECTS = 32
PREFETCH_EVERY_S = 0.05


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


# ---------------------------------------------------------------------- what the loop sees
@dataclass(frozen=True)
class StartsArrived:
    trajectory: int
    starts: tuple[StartReached, ...]


@dataclass(frozen=True)
class RolloutEnded:
    trajectory: int
    summary: RolloutSummary


@dataclass(frozen=True)
class SegmentsEnded:
    outcomes: list[SegmentOutcome]


@dataclass(frozen=True)
class Waited:
    """After each wait on Ray (something ended, or a second passed)."""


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


class RolloutStreams:
    """An iteration's rollout streams (Ray streaming generators), by trajectory. A lost one is
    rolled out again from its seed on the worker the group chooses (the same start states:
    segments already handed out are kept)."""

    def __init__(self, group: ActorGroup | None, weights_ref, t: int, seeds: list[int],
                 interval_s: float, iteration: int):
        self.group, self.weights_ref, self.t, self.seeds = group, weights_ref, t, seeds
        self.interval_s, self.iteration = interval_s, iteration
        self.streams: dict = {}  # streaming generator -> (trajectory, worker)

    def start(self, j: int, worker: int) -> None:
        worker %= len(self.group)
        ref = self.group[worker].rollout_stream.remote(self.weights_ref, self.t, self.seeds[j],
                                                       self.interval_s)
        self.streams[ref] = (j, worker)

    def refs(self) -> list:
        return list(self.streams)

    def __contains__(self, ref) -> bool:
        return ref in self.streams

    def __bool__(self) -> bool:
        return bool(self.streams)

    def read(self, ref):
        """The stream's next item as an event (None: it ended, or was lost and runs again)."""
        j, worker = self.streams[ref]
        read = self.group.read_stream(ref, (self.iteration, j),
                                      f"rollout {j} of iteration {self.iteration}", worker)
        if read.ended or read.again_on is not None:
            del self.streams[ref]
            if read.again_on is not None:
                self.start(j, read.again_on)
            return None
        if isinstance(read.item, StartsReached):
            return StartsArrived(j, read.item.starts)
        return RolloutEnded(j, read.item)


def events(sched: SegmentScheduler, streams: RolloutStreams | None = None, clock=None):
    """What happens while segments (and rollout streams) are out, one event at a time, and
    ``Waited`` after each wait; ``clock.waited`` adds up the seconds spent in ``ray.wait``."""
    while streams or sched.pending:
        refs = (streams.refs() if streams else []) + sched.refs()
        if not refs:  # everything queued is backing off while a worker restarts
            time.sleep(0.1)
        else:
            began = time.perf_counter()
            ready, _ = ray.wait(refs, num_returns=1, timeout=1.0)
            if clock is not None:
                clock.waited += time.perf_counter() - began
            for ref in ready:
                if streams and ref in streams:
                    event = streams.read(ref)
                    if event is not None:
                        yield event
                else:
                    yield SegmentsEnded(sched.handle_ready([ref]))
        sched.tick()
        yield Waited()


class _Prefetch:
    """Finished calls' data objects on their way to the learner (``PREFETCH_*``)."""

    def __init__(self, learner):
        self.learner, self.waiting, self.sent_at = learner, {}, time.perf_counter()

    def add(self, outcomes: list[SegmentOutcome]) -> None:
        for o in outcomes:  # one data object per call
            self.waiting.setdefault(o.data.ref.hex(), o.data.ref)

    def send_if_due(self, last: bool) -> bool:
        due = (len(self.waiting) >= PREFETCH_OBJECTS or last
               or time.perf_counter() - self.sent_at > PREFETCH_EVERY_S)
        if self.learner is None or not self.waiting or not due:
            return False
        self.learner.prefetch(list(self.waiting.values()))
        self.waiting, self.sent_at = {}, time.perf_counter()
        return True


class _Iteration:
    """One ``collect``'s state: its rollouts, the events it emits (each phase once), its clock."""

    def __init__(self, config: Config, iteration: int, on_event):
        self.config, self.iteration, self.emit = config, iteration, on_event or (lambda e: None)
        self.trajectories: dict[int, RolloutSummary] = {}
        self.said: set[str] = set()
        self.began = time.perf_counter()
        self.search_began = self.rollouts_done_at = None
        self.waited = 0.0  # in ray.wait: the rest of the search phase the driver was busy

    def phase(self, name: str) -> None:
        if name not in self.said:
            self.said.add(name)
            self.emit(PhaseStarted(self.iteration, name))

    def tasks(self, event: StartsArrived) -> list[SegmentTask]:
        seed, it, j = self.config.run.seed, self.iteration, event.trajectory
        return [SegmentTask((it, j, s.index), s.snapshot, segment_seed(seed, it, j, s.index))
                for s in event.starts]

    def ended(self, event: RolloutEnded) -> None:
        self.trajectories[event.trajectory] = event.summary
        if len(self.trajectories) == self.config.algo.rollouts:
            self.rollouts_done_at = time.perf_counter()

    def progress(self, sched: SegmentScheduler) -> None:
        self.emit(Progress(self.iteration, len(sched.done), len(sched.expected),
                           len(self.trajectories), self.config.algo.rollouts,
                           time.perf_counter() - self.search_began))


class SegmentPipeline:
    def __init__(self, config: Config, mcts: ActorGroup, rollout: ActorGroup | None = None,
                 learner=None):
        self.config = config
        self.mcts = mcts
        self.rollout = rollout
        self.learner = learner  # a LearnerClient to prefetch to (None: the data stays put)
        self.scheduler: SegmentScheduler | None = None  # the current job's

    def _scheduler(self, weights_ref, t: int) -> SegmentScheduler:
        self.scheduler = SegmentScheduler(self.mcts, weights_ref, t, self.config.search,
                                          MAX_IN_FLIGHT_PER_WORKER * len(self.mcts),
                                          batch=self.config.scheduling.segment_batch)
        return self.scheduler

    # ------------------------------------------------------------------ a training iteration
    def collect(self, weights_ref, iteration: int, on_event=None, rollout_ref=None
                ) -> Collected:
        """Roll out ``algo.rollouts`` trajectories with ``rollout_ref`` (default: the searching
        policy's ``weights_ref``) and search every start state's segment around
        ``weights_ref``; returns when the last segment is back."""
        run = _Iteration(self.config, iteration, on_event)
        sched = self._scheduler(weights_ref, self.config.algo.segment_length)
        run.phase("rollouts")
        streams, first = self._roll_out(rollout_ref or weights_ref, iteration)
        run.emit(RolloutsSubmitted(iteration))
        run.search_began = time.perf_counter()
        prefetch = _Prefetch(self.learner)
        for event in itertools.chain(first, events(sched, streams, run)):
            if isinstance(event, StartsArrived):
                sched.add(*run.tasks(event))
            elif isinstance(event, RolloutEnded):
                run.ended(event)
            elif isinstance(event, SegmentsEnded):
                prefetch.add(event.outcomes)
            elif isinstance(event, Waited):
                if prefetch.send_if_due(last=not sched.pending):
                    run.phase("fetch")
                run.progress(sched)
            if sched.calls:
                run.phase("search")
        done = time.perf_counter()
        return Collected(run.trajectories, [sched.done[k] for k in sorted(sched.done)],
                         sched.stats, run.began, run.search_began, run.rollouts_done_at, done,
                         done - run.search_began - run.waited)

    def _roll_out(self, weights_ref, iteration: int):
        """The iteration's rollouts: streaming (pipelined: each start state the moment it is
        reached) or all at once (their events, in order). Returns (streams, events so far)."""
        c = self.config
        seeds = [rollout_seed(c.run.seed, iteration, j) for j in range(c.algo.rollouts)]
        streams = RolloutStreams(self.rollout, weights_ref, c.algo.segment_length, seeds,
                                 c.scheduling.stream_interval_s, iteration)
        if c.scheduling.pipeline:
            for j in range(len(seeds)):
                streams.start(j, j)
            return streams, []
        results = self.rollout.call_all(
            "rollout", [(weights_ref, c.algo.segment_length, s) for s in seeds],
            where=f"rollouts of iteration {iteration}")
        first = []
        for j, (starts, summary) in enumerate(results):
            first += [StartsArrived(j, tuple(StartReached(i, snap)
                                             for i, snap in enumerate(starts))),
                      RolloutEnded(j, summary)]
        return streams, first

    # ------------------------------------------------------------------ search only
    def search(self, weights_ref, tasks: list[SegmentTask], t: int, on_event=None
               ) -> tuple[list[SegmentOutcome], float]:
        """Every task's segment on the MCTS workers (Figure 3, benchmarks); the outcomes in
        key order and the wall-clock from the first submission to the last result."""
        emit = on_event or (lambda event: None)
        sched = self._scheduler(weights_ref, t)
        began = time.perf_counter()
        sched.add(*tasks)
        for event in events(sched):
            if isinstance(event, Waited):
                emit(Progress(0, len(sched.done), len(sched.expected), 0, 0,
                              time.perf_counter() - began))
        return [sched.done[k] for k in sorted(sched.done)], time.perf_counter() - began
