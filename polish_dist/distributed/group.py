"""Actors of one role, and what to do when one fails: every timeout, deadline, restart, backoff
and retry budget of a run, for every role and every moment of it, decided here.

Actors are created with ``max_restarts=-1``: Ray brings a dead one back. A lost call is run
again, at most ``fault_tolerance.max_retries`` times (then the run stops with one line), and
never before the actor it goes to answers again (a call sent to an actor still restarting
would only fail again and spend the budget):

- start-up (``wait_up``): every actor constructed, however often one was lost meanwhile;
- synchronous work (``call_all``, ``retrying``: the warm-up, the learner's part of an
  iteration, evaluation and validation episodes) runs again once the actors answer, after an
  optional ``on_restart`` that puts state back (the learner's last checkpoint). A stateful
  actor that Ray restarted *between* two calls answers the next one as a stranger
  (``LearnerRestarted``); ``get_stateful`` turns that answer into the same lost-actor case;
- the event loops' calls: each segment call is an ``InFlight`` record (its tasks, worker,
  refs, when it began). ``answer`` reads one and, if it was lost, decides which of its tasks
  run again and from when; ``overdue`` restarts the workers of calls past their deadline
  (``fault_tolerance.segment_timeout_s`` a segment) and decides the same for them; a
  worker that lost a call is avoided for a while (``suspect``). A lost rollout stream is
  counted and a live worker chosen for it again (``read_stream``). The scheduler only places
  what these return; no Ray exception leaves this module except a lost actor's inside
  ``retrying``.

A call that *raised* is a real error and stops the run with one line; a call with no answer
within ``fault_tolerance.call_timeout_s`` stops the run, its checkpoints intact.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import ray
from ray.exceptions import (ActorUnavailableError, GetTimeoutError, RayActorError, RayError,
                            RayTaskError)

from polish_dist.config import FaultToleranceConfig
from polish_dist.distributed.messages import LearnerRestarted
from polish_dist.errors import PolishError, first_line

log = logging.getLogger("polish_dist")

# A worker that lost a call gets none while another is free, for this long (it is restarting).
SUSPECT_S = 30.0
# A task whose worker is still coming back after its last failure waits this long before it is
# sent again (to whichever worker is free then), at no cost to its budget.
BACKOFF_S = 0.5


def raise_if_code_error(exc: BaseException, where: str) -> None:
    """A remote call that raised (as opposed to a lost worker) is a real error: running it
    again would only raise again. Re-raise it as a one-line ``PolishError``."""
    if isinstance(exc, RayTaskError) and not isinstance(exc, RayActorError):
        cause = getattr(exc, "cause", None) or exc
        if isinstance(cause, PolishError):
            raise type(cause)(f"{where}: {cause}") from None
        raise PolishError(f"{where} failed: {type(cause).__name__}: {first_line(cause)}") from None


class ActorRestarted(Exception):
    """A stateful actor answered as a new incarnation: the state the call needed is gone."""


LOST = (RayActorError, ActorRestarted)


@dataclass
class InFlight:
    """A call in flight: its tasks, the worker it went to, its two refs, and when the worker
    began it (None while it waits behind another call on the same worker). A task has a
    ``key``, ``attempts``, ``submitted`` and ``not_before`` (``scheduler.SegmentTask``)."""

    tasks: list
    worker: int
    summary_ref: object  # what the driver reads
    data_ref: object  # what the learner reads
    started: float | None  # perf_counter
    behind: InFlight | None = None  # the call it was queued behind on its worker
    finished: float | None = None  # when its last task ended (the worker's clock)

    @property
    def name(self) -> str:
        keys = [t.key for t in self.tasks]
        return (str(keys[0]) if len(keys) == 1
                else f"{keys[0]} (and {len(keys) - 1} more in its batch)")


@dataclass
class Lost:
    """What the group decided for a lost call: ``again``, its tasks to run again in their
    order (each task's ``not_before`` says from when); whether a worker was lost or hung."""

    again: list
    worker_lost: bool = False
    timed_out: bool = False


@dataclass
class Answer:
    value: object = None
    lost: Lost | None = None


@dataclass
class StreamRead:
    """A streaming call's next item, or that it ended, or, lost with its actor, the worker to
    run it again on."""

    item: object = None
    ended: bool = False
    again_on: int | None = None


@dataclass
class ActorGroup:
    actors: list
    fault_tolerance: FaultToleranceConfig = field(default_factory=FaultToleranceConfig)
    role: str = "worker"

    def __post_init__(self):
        self.actors = list(self.actors)
        self.call_timeout_s = self.fault_tolerance.call_timeout_s
        self.task_timeout_s = self.fault_tolerance.segment_timeout_s
        self.max_retries = self.fault_tolerance.max_retries
        self._failures: dict = {}  # key -> failures so far (``failed``)
        self.suspect_until = [0.0] * len(self.actors)

    def __len__(self) -> int:
        return len(self.actors)

    def __getitem__(self, index: int):
        return self.actors[index]

    # ------------------------------------------------------------------ answers
    def get(self, refs, where: str = "a remote call", timeout: float | None = None):
        """``ray.get`` that never waits forever and turns an error raised inside an actor into
        a one-line ``PolishError``; a lost actor's ``RayActorError`` passes through."""
        timeout = timeout or self.call_timeout_s
        try:
            return ray.get(refs, timeout=timeout)
        except RayTaskError as exc:
            raise_if_code_error(exc, where)
            raise
        except GetTimeoutError:
            raise PolishError(f"{where}: no answer within fault_tolerance.call_timeout_s = "
                              f"{timeout:g}s; the run stops (its checkpoints are intact)") from None

    def get_stateful(self, ref, where: str):
        """``get`` for a call that carried the incarnation it was meant for: an actor Ray
        restarted since answers ``LearnerRestarted``, which is raised as ``ActorRestarted``."""
        value = self.get(ref, where)
        if isinstance(value, LearnerRestarted):
            raise ActorRestarted(where)
        return value

    # ------------------------------------------------------------------ synchronous work
    def retrying(self, where: str, work, on_restart=None, index: int = 0):
        """``work()`` (any calls on this group's actor ``index``) and its result; if the actor
        is lost in it, once it is back and ``on_restart()`` ran (itself retried: the actor can
        be lost again while its state goes back), ``work()`` again."""
        for attempt in range(self.max_retries + 1):
            try:
                if attempt and on_restart is not None:
                    on_restart()
                return work()
            except LOST:
                self._give_up_after(attempt + 1, where)
                log.warning("the %s was lost during %s; running it again once it is back",
                            self.role, where)
                self.until_alive(index)

    def call_all(self, method: str, args: list[tuple], where: str | None = None) -> list:
        """``method(*args[i])`` on actor ``i % len``, all at once; if one of them dies, the
        whole set again once every actor answers (the calls are pure functions of their
        arguments)."""
        where = where or f"{self.role}.{method}"
        for attempt in range(self.max_retries + 1):
            refs = [getattr(self.actors[i % len(self.actors)], method).remote(*a)
                    for i, a in enumerate(args)]
            try:
                return self.get(refs, where)
            except RayActorError:
                self._give_up_after(attempt + 1, where)
                log.warning("one %s was lost during %s; running the calls again once it is back",
                            self.role, where)
                self.until_all_alive()

    # ------------------------------------------------------------------ the event loops' calls
    def answer(self, call: InFlight) -> Answer:
        """A finished call's summary, or what to do now that it was lost."""
        try:
            return Answer(value=ray.get(call.summary_ref, timeout=60))
        except RayError as exc:  # a lost worker or node (run again), or the code raised
            return Answer(lost=self._lost(call, exc))

    def overdue(self, calls, now: float) -> list[tuple[InFlight, Lost]]:
        """Calls running past their deadline (``task_timeout_s`` per task): each one's worker
        is restarted, and each call's tasks decided like a lost call's. Its result, if it ever
        comes, is dropped as a duplicate or ignored."""
        out = []
        for call in calls:
            limit = self.task_timeout_s * len(call.tasks)
            if call.started is None or now - call.started <= limit:
                continue
            log.warning("segment %s exceeded %.0f s on worker %d: restarting the worker and "
                        "running the segment again", call.name, limit, call.worker)
            self.restart(call.worker)
            out.append((call, self._lost(call, TimeoutError("segment timeout"))))
        return out

    def suspect(self, worker: int, now: float) -> bool:
        """Whether a worker lost a call a moment ago (prefer the others while it restarts)."""
        return self.suspect_until[worker] > now

    def _lost(self, call: InFlight, exc: BaseException) -> Lost:
        raise_if_code_error(exc, f"segment {call.name}")
        now = time.perf_counter()
        lost = Lost([], timed_out=isinstance(exc, TimeoutError))
        restarting = all(self._waits_on_restart(t, exc, now) for t in call.tasks)
        if isinstance(exc, (RayActorError, TimeoutError)) and not restarting:
            lost.worker_lost = isinstance(exc, RayActorError)
            self.suspect_until[call.worker] = now + SUSPECT_S
        for task in call.tasks:
            if self._waits_on_restart(task, exc, now):
                task.not_before = now + BACKOFF_S  # not a new failure: its worker is coming back
            else:
                task.attempts = self.failed(task.key, f"segment {task.key}", exc,
                                            f"running it again (it was on worker {call.worker})")
            lost.again.append(task)
        return lost

    def _waits_on_restart(self, task, exc: BaseException, now: float) -> bool:
        """The worker it went to is still restarting after an earlier failure."""
        return (isinstance(exc, ActorUnavailableError) and task.attempts > 0
                and now - task.submitted < self.task_timeout_s * (self.max_retries + 1))

    def read_stream(self, ref, key, where: str, worker: int) -> StreamRead:
        """The next item of a streaming call (a rollout stream) made on ``worker``. If the
        worker was lost, the stream is counted against ``key``'s budget and the next worker,
        once it answers, is the one to roll it out again on."""
        try:
            return StreamRead(ray.get(next(ref), timeout=self.call_timeout_s))
        except StopIteration:
            return StreamRead(ended=True)
        except RayError as exc:
            raise_if_code_error(exc, where)
            self.failed(key, where, exc, "rolling it out again")
            worker = (worker + 1) % len(self.actors)
            self.until_alive(worker)
            return StreamRead(again_on=worker)

    def failed(self, key, where: str, exc: BaseException, again: str = "running it again"
               ) -> int:
        """A call of an event loop was lost: count it against ``key``'s budget, warn, and
        return how many times it failed; over the budget, the one-line error that stops the
        run."""
        failures = self._failures[key] = self._failures.get(key, 0) + 1
        if failures > self.max_retries:
            raise PolishError(f"{where} failed {failures} times (last: {type(exc).__name__}); "
                              f"giving up (fault_tolerance.max_retries = {self.max_retries})")
        log.warning("%s: %s; %s (attempt %d)", where, type(exc).__name__, again, failures + 1)
        return failures

    def _give_up_after(self, failures: int, where: str) -> None:
        if failures > self.max_retries:
            raise PolishError(f"{where}: the {self.role} was lost {failures} times; giving up "
                              f"(fault_tolerance.max_retries = {self.max_retries})") from None

    # ------------------------------------------------------------------ restarts
    def restart(self, index: int) -> None:
        """Kill the actor (a hung one); Ray starts it again."""
        ray.kill(self.actors[index], no_restart=False)

    def until_alive(self, index: int, where: str = "a restart") -> None:
        """Wait for a (re)starting actor to answer (at most fault_tolerance.call_timeout_s).
        An actor whose constructor raised is an error, not a lost process."""
        deadline = time.perf_counter() + self.call_timeout_s
        while True:
            try:
                self.get(self.actors[index].pid.remote(), f"{self.role} {where}",
                         timeout=max(1.0, deadline - time.perf_counter()))
                return
            except RayActorError as exc:
                if exc.actor_init_failed:
                    raise PolishError(f"a {self.role} could not be constructed: "
                                      f"{first_line(exc)}") from None
                if time.perf_counter() > deadline:
                    raise PolishError(f"the {self.role} did not come back after {where} "
                                      "within fault_tolerance.call_timeout_s") from None
                time.sleep(0.2)

    def until_all_alive(self, where: str = "a restart") -> None:
        for index in range(len(self.actors)):
            self.until_alive(index, where)

    def wait_up(self) -> None:
        """Every actor constructed (imports, env), however often one is lost meanwhile."""
        self.until_all_alive("start-up")
