"""Handing segments to MCTS workers: a bounded number of calls in flight, results streamed back
with ``ray.wait``, failed or hung calls re-run elsewhere.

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

import logging
import math
import time
from collections import deque
from dataclasses import dataclass

import ray
from ray.exceptions import ActorUnavailableError, RayActorError, RayError

from polish_dist.distributed.group import ActorGroup, raise_if_code_error
from polish_dist.distributed.messages import Key, SegmentData, SegmentSummary

log = logging.getLogger("polish_dist")


@dataclass
class SegmentTask:
    key: Key
    start: object  # Snapshot
    seed: int
    attempts: int = 0
    submitted: float = 0.0
    not_before: float = 0.0  # retry backoff: don't dispatch before this time


# Ray's cost per call, paid serially by the driver (docs/speedup.md), and how busy automatic
# batch sizes let that make the driver.
CALL_COST_S = 0.0016
DRIVER_BUSY = 0.5
# A worker's wait between two calls queued one behind the other is measured (18 ms on 32
# emulated workers sharing 2 cores, against 0.27 s segments at t = 1); automatic batch sizes
# keep it under this share of a call (0.2% measured better than 1% at t = 4: docs/speedup.md).
WORKER_WAIT = 0.002


@dataclass
class _Call:
    tasks: list[SegmentTask]
    worker: int
    summary_ref: object  # the list of the call's summaries (the driver reads it)
    data_ref: object  # the list of its full results, one object (the learner reads it)
    started: float | None  # when the worker began it: None while queued behind another call
    behind: _Call | None = None  # the call it was queued behind on its worker
    finished: float | None = None  # when its last segment ended (the worker's clock)


@dataclass
class SegmentOutcome:
    key: Key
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
    def __init__(self, workers: list, weights_ref, t: int, settings, max_in_flight: int,
                 segment_timeout_s: float, max_retries: int, batch: int | None = None,
                 group: ActorGroup | None = None):
        """``group``: the MCTS workers' ``ActorGroup``, which restarts a hung worker and keeps
        every segment's retry budget (by default a group of ``workers``)."""
        self.workers = workers
        self.group = group or ActorGroup(workers, segment_timeout_s, max_retries, "MCTS worker")
        self.weights_ref = weights_ref
        self.t = t
        self.settings = settings
        self.max_in_flight = max_in_flight
        self.segment_timeout_s = segment_timeout_s
        self.max_retries = max_retries
        self.queue: deque[SegmentTask] = deque()
        self.calls: dict = {}  # summary_ref -> _Call
        self.queued: list[list] = [[] for _ in workers]  # each worker's calls, in its order
        self.suspect_until = [0.0] * len(workers)  # prefer other workers while one restarts
        self.done: dict[tuple, SegmentOutcome] = {}
        self.stats = SchedulerStats()
        self.expected: set[tuple] = set()
        self._last_deadline_check = time.time()
        self.batch = batch  # segments per call; None: sized from the measured segment time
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
            task.submitted = time.time()
            self.queue.append(task)
        self._dispatch()

    def batch_size(self) -> int:
        """Segments per call now: the fixed ``batch``, else as many as keep the driver's
        per-call work for all workers under DRIVER_BUSY of a segment's time and a worker's
        measured wait between calls under WORKER_WAIT of a call (1 until a segment time is
        known); never more than an even share of the queue over the workers, rounded down: no
        batch forms while fewer segments wait than there are workers."""
        if self.batch is not None:
            wanted = self.batch
        elif self._segment_s is None:
            wanted = 1
        else:
            per_call = max(len(self.workers) * CALL_COST_S / DRIVER_BUSY,
                           (self._gap_s or 0.0) / WORKER_WAIT)
            wanted = math.ceil(per_call / self._segment_s)
        return max(1, min(wanted, len(self.queue) // len(self.workers)))

    def _dispatch(self) -> None:
        while self.queue and len(self.calls) < self.max_in_flight:
            now = time.time()
            if self.queue[0].not_before > now:
                break  # backing off (a worker is restarting); check_deadlines dispatches later
            worker = min(range(len(self.workers)),
                         key=lambda i: (self.suspect_until[i] > now, len(self.queued[i]), i))
            size = self.batch_size()
            if size > 1 and self.queued[worker]:
                # While the queue is long enough to batch, calls go only to idle workers: a
                # batch queued behind a busy worker's call would hold its segments back while
                # other workers free up. (A short queue keeps one call ahead on each worker.)
                break
            tasks = [self.queue.popleft()]
            while self.queue and len(tasks) < size and self.queue[0].not_before <= now:
                tasks.append(self.queue.popleft())
            actor = self.workers[worker]
            submit_began = time.perf_counter()
            summary_ref, data_ref = actor.run_segments.options(num_returns=2).remote(
                [task.start for task in tasks], self.weights_ref, self.t, self.settings,
                [task.seed for task in tasks], [task.key for task in tasks])
            self.stats.calls += 1
            self.stats.driver_s += time.perf_counter() - submit_began
            # An actor runs its calls one after another: a call's clock starts when it reaches
            # the head of its worker's queue.
            behind = self.queued[worker][-1] if self.queued[worker] else None
            call = _Call(tasks, worker, summary_ref, data_ref, None if behind else now, behind)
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
            now = time.time()
            self._dequeue(call, now)
            read_began = time.perf_counter()
            try:
                summaries = ray.get(ref, timeout=60)
            except RayError as exc:  # a lost worker or node (retried), or the code raised
                self._retry(call, exc)
                continue
            finally:
                self.stats.driver_s += time.perf_counter() - read_began
            self._measure_gap(call, summaries)
            for index, (task, summary) in enumerate(zip(call.tasks, summaries)):
                self._segment_s = _moving_average(self._segment_s, summary.seconds)
                if task.key in self.done:
                    continue  # a re-run whose first result came back after all
                outcome = SegmentOutcome(task.key, summary, SegmentData(call.data_ref, index),
                                         call.worker)
                self.done[task.key] = outcome
                out.append(outcome)
        self._dispatch()
        return out

    def _measure_gap(self, call: _Call, summaries: list[SegmentSummary]) -> None:
        """A call queued behind another one on its worker: the worker's wait between the two
        (its own clock), which is Ray's per-call cost on the worker side."""
        call.finished = summaries[-1].finished
        previous, call.behind = call.behind, None  # (no chain of finished calls kept)
        if previous is None or previous.finished is None:
            return
        self._gap_s = _moving_average(self._gap_s,
                                      max(0.0, summaries[0].received - previous.finished))

    def tick(self) -> None:
        """Call between waits: dispatches tasks whose backoff ended, checks deadlines (1/s)."""
        now = time.time()
        if now - self._last_deadline_check >= 1.0:
            self._last_deadline_check = now
            self.check_deadlines()
        self._dispatch()

    def _dequeue(self, call: _Call, now: float) -> None:
        queue = self.queued[call.worker]
        if call in queue:
            queue.remove(call)
        if queue and queue[0].started is None:
            queue[0].started = now

    def check_deadlines(self) -> None:
        """A call running past ``segment_timeout_s`` gets its worker restarted and runs again."""
        now = time.time()
        for ref, call in list(self.calls.items()):
            limit = self.segment_timeout_s * len(call.tasks)
            if call.started is not None and now - call.started > limit:
                self.stats.timeouts += 1
                log.warning("segment %s exceeded %.0f s on worker %d: restarting the worker and "
                            "running the segment again", _keys(call), limit, call.worker)
                self.group.restart(call.worker)
                # Its result, if it ever comes, is dropped as a duplicate or ignored.
                self.calls.pop(ref)
                self._dequeue(call, now)
                self._retry(call, TimeoutError("segment timeout"))
        self._dispatch()

    def _retry(self, call: _Call, exc: BaseException) -> None:
        raise_if_code_error(exc, f"segment {_keys(call)}")
        now = time.time()
        restarting = all(self._waits_on_restart(t, exc, now) for t in call.tasks)
        if isinstance(exc, (RayActorError, TimeoutError)) and not restarting:
            self.stats.worker_failures += isinstance(exc, RayActorError)
            self.suspect_until[call.worker] = now + 30.0
        for task in reversed(call.tasks):  # back at the head of the queue, in their order
            self._retry_task(task, call.worker, exc, now)

    def _waits_on_restart(self, task: SegmentTask, exc: BaseException, now: float) -> bool:
        """The worker it went to is still restarting after an earlier failure: not a new
        failure."""
        return (isinstance(exc, ActorUnavailableError) and task.attempts > 0
                and now - task.submitted < self.segment_timeout_s * (self.max_retries + 1))

    def _retry_task(self, task: SegmentTask, worker: int, exc: BaseException,
                    now: float) -> None:
        if self._waits_on_restart(task, exc, now):
            # Wait a little and send it again (to whichever worker is free then).
            task.not_before = now + 0.5
            self.queue.appendleft(task)
            self.stats.retries += 1
            return
        task.attempts = self.group.failed(task.key, f"segment {task.key}", exc,
                                          f"running it again (it was on worker {worker})")
        self.stats.retries += 1
        self.queue.appendleft(task)


def _moving_average(average: float | None, value: float) -> float:
    return value if average is None else 0.8 * average + 0.2 * value


def _keys(call: _Call) -> str:
    keys = [t.key for t in call.tasks]
    return str(keys[0]) if len(keys) == 1 else f"{keys[0]} (and {len(keys) - 1} more in its batch)"
