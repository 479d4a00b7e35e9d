"""Handing segments to MCTS workers: which worker gets which segments, how many at once, and a
bounded number of calls in flight. What happens to a lost or hung call is the actor group's
decision (``group.ActorGroup.answer`` / ``overdue``); the scheduler puts back in its queue what
the group says runs again.

Calls are idempotent (a segment's result depends only on its inputs and seed), so re-running one
is always safe; the first result for a key is kept and any later duplicate is dropped, which
makes every segment's data land in the dataset exactly once.

Short segments travel in batches. Each call costs Ray on both ends: the driver ~1.6 ms
(submission and collection, paid serially: with W workers and segments of s seconds the driver
is busy W x 1.6 ms / s of the time), and each worker a wait between one call and the next one
queued behind it, which the scheduler measures from the workers' own clocks (18 ms on 32
emulated workers sharing 2 cores). A call then carries several queued segments, as many as
keep the driver at most half busy and a worker's wait under 0.2% of a call. A batch only takes
segments already waiting (it never holds one back), and no more than an even share of the
queue over the workers, rounded down (a big batch at the end would leave the others idle); its
deadline is the sum of its segments'. A failed batch's segments are re-run one by one, like
any call's. A call returns two objects whatever it carries: its summaries, which the driver
reads, and its results, which the learner reads (docs/speedup.md, "Short segments").
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

from polish_dist.distributed.group import ActorGroup, InFlight, Lost
from polish_dist.distributed.messages import SegmentData, SegmentJob, SegmentSummary

__all__ = ["SchedulerStats", "SegmentOutcome", "SegmentScheduler", "SegmentTask"]


@dataclass
class SegmentTask:
    """A segment to search, with what its recovery needs (the group reads and sets the last
    three)."""

    key: tuple
    start: object  # Snapshot
    seed: int
    attempts: int = 0  # failures counted against its budget so far
    submitted: float = 0.0  # when it was first queued (perf_counter)
    not_before: float = 0.0  # backoff: not sent again before this (perf_counter)

    def job(self) -> SegmentJob:
        """What the worker needs of it."""
        return SegmentJob(self.key, self.start, self.seed)


# Ray's cost per call, paid serially by the driver (docs/speedup.md), and how busy automatic
# batch sizes let that make the driver.
CALL_COST_S = 0.0016
DRIVER_BUSY = 0.5
# A worker's wait between two calls queued one behind the other is measured (18 ms on 32
# emulated workers sharing 2 cores, against 0.27 s segments at t = 1); automatic batch sizes
# keep it under this share of a call (0.2% measured better than 1% at t = 4: docs/speedup.md).
WORKER_WAIT = 0.002
# how often the calls in flight are checked against their deadlines
DEADLINE_CHECK_S = 1.0


@dataclass
class SegmentOutcome:
    key: tuple
    summary: SegmentSummary
    data: SegmentData  # where the full SegmentResult is (the learner fetches it)
    worker: int


@dataclass
class SchedulerStats:
    retries: int = 0
    timeouts: int = 0
    worker_failures: int = 0
    calls: int = 0  # segment calls made (fewer than segments when they travel in batches)
    driver_s: float = 0.0  # the driver's time submitting calls and reading their summaries


class SegmentScheduler:
    def __init__(self, group: ActorGroup, weights_ref, t: int, settings, max_in_flight: int,
                 batch: int | None = None):
        """``group``: the MCTS workers (and what to do when one fails); ``batch``: segments
        per call (None: sized from the measured segment time)."""
        self.group = group
        self.weights_ref = weights_ref
        self.t = t
        self.settings = settings
        self.max_in_flight = max_in_flight
        self.queue: deque[SegmentTask] = deque()
        self.calls: dict = {}  # summary_ref -> InFlight
        self.queued: list[list] = [[] for _ in range(len(group))]  # each worker's calls, in order
        self.done: dict[tuple, SegmentOutcome] = {}
        self.stats = SchedulerStats()
        self.expected: set[tuple] = set()
        self._last_deadline_check = time.perf_counter()
        self.batch = batch
        self._segment_s: float | None = None  # moving average of a segment's time on a worker
        self._gap_s: float | None = None  # moving average of a worker's wait between calls

    # ------------------------------------------------------------------ submitting
    def add(self, *tasks: SegmentTask) -> None:
        """Queue segments and hand out what the workers can take (several at once: batches
        can form from them)."""
        for task in tasks:
            if task.key in self.expected:
                continue  # a re-run rollout re-yields starts we already have
            self.expected.add(task.key)
            task.submitted = time.perf_counter()
            self.queue.append(task)
        self._dispatch()

    def batch_size(self) -> int:
        """Segments per call now: the fixed ``batch``, else as many as keep the driver's
        per-call work for all workers under DRIVER_BUSY of a segment's time and a worker's
        measured wait between calls under WORKER_WAIT of a call (1 until a segment time is
        known); never more than an even share of the queue over the workers, rounded down: no
        batch forms while fewer segments wait than there are workers."""
        workers = len(self.group)
        if self.batch is not None:
            wanted = self.batch
        elif self._segment_s is None:
            wanted = 1
        else:
            per_call = max(workers * CALL_COST_S / DRIVER_BUSY, (self._gap_s or 0.0) / WORKER_WAIT)
            wanted = math.ceil(per_call / self._segment_s)
        return max(1, min(wanted, len(self.queue) // workers))

    def _dispatch(self) -> None:
        while self.queue and len(self.calls) < self.max_in_flight:
            now = time.perf_counter()
            if self.queue[0].not_before > now:
                break  # backing off (a worker is restarting); tick dispatches later
            worker = min(range(len(self.group)),
                         key=lambda i: (self.group.suspect(i, now), len(self.queued[i]), i))
            size = self.batch_size()
            if size > 1 and self.queued[worker]:
                # While the queue is long enough to batch, calls go only to idle workers: a
                # batch queued behind a busy worker's call would hold its segments back while
                # other workers free up. (A short queue keeps one call ahead on each worker.)
                break
            tasks = [self.queue.popleft()]
            while self.queue and len(tasks) < size and self.queue[0].not_before <= now:
                tasks.append(self.queue.popleft())
            self._submit(tasks, worker, now)

    def _submit(self, tasks: list[SegmentTask], worker: int, now: float) -> None:
        submit_began = time.perf_counter()
        summary_ref, data_ref = self.group[worker].run_segments.options(num_returns=2).remote(
            [task.job() for task in tasks], self.weights_ref, self.t, self.settings)
        self.stats.calls += 1
        self.stats.driver_s += time.perf_counter() - submit_began
        # An actor runs its calls one after another: a call's clock starts when it reaches the
        # head of its worker's queue.
        behind = self.queued[worker][-1] if self.queued[worker] else None
        call = InFlight(tasks, worker, summary_ref, data_ref, None if behind else now, behind)
        self.calls[summary_ref] = call
        self.queued[worker].append(call)

    # ------------------------------------------------------------------ collecting
    @property
    def pending(self) -> int:
        return len(self.queue) + len(self.calls)

    def refs(self) -> list:
        return list(self.calls)

    def handle_ready(self, ready: list) -> list[SegmentOutcome]:
        """Process summary refs that ``ray.wait`` returned; returns the new outcomes."""
        out = []
        for ref in ready:
            call = self.calls.pop(ref, None)
            if call is None:
                continue
            self._dequeue(call, time.perf_counter())
            read_began = time.perf_counter()
            answer = self.group.answer(call)
            self.stats.driver_s += time.perf_counter() - read_began
            if answer.lost is not None:
                self._again(answer.lost)
                continue
            self._measure_gap(call, answer.value)
            for index, (task, summary) in enumerate(zip(call.tasks, answer.value)):
                self._segment_s = _moving_average(self._segment_s, summary.seconds)
                if task.key in self.done:
                    continue  # a re-run whose first result came back after all
                outcome = SegmentOutcome(task.key, summary, SegmentData(call.data_ref, index),
                                         call.worker)
                self.done[task.key] = outcome
                out.append(outcome)
        self._dispatch()
        return out

    def _measure_gap(self, call: InFlight, summaries: list[SegmentSummary]) -> None:
        """A call queued behind another one on its worker: the worker's wait between the two
        (its own clock), which is Ray's per-call cost on the worker side."""
        call.finished = summaries[-1].finished
        previous, call.behind = call.behind, None  # (no chain of finished calls kept)
        if previous is None or previous.finished is None:
            return
        self._gap_s = _moving_average(self._gap_s,
                                      max(0.0, summaries[0].received - previous.finished))

    def tick(self) -> None:
        """Call between waits: checks the deadlines (once a second), dispatches what can go."""
        now = time.perf_counter()
        if now - self._last_deadline_check >= DEADLINE_CHECK_S:
            self._last_deadline_check = now
            for call, lost in self.group.overdue(list(self.calls.values()), now):
                self.calls.pop(call.summary_ref)
                self._dequeue(call, now)
                self._again(lost)
        self._dispatch()

    def _again(self, lost: Lost) -> None:
        """A lost call's tasks back at the head of the queue, in their order."""
        self.stats.retries += len(lost.again)
        self.stats.timeouts += lost.timed_out
        self.stats.worker_failures += lost.worker_lost
        self.queue.extendleft(reversed(lost.again))

    def _dequeue(self, call: InFlight, now: float) -> None:
        queue = self.queued[call.worker]
        if call in queue:
            queue.remove(call)
        if queue and queue[0].started is None:
            queue[0].started = now


def _moving_average(average: float | None, value: float) -> float:
    return value if average is None else 0.8 * average + 0.2 * value
