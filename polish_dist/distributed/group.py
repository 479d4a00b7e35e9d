"""Actors of one role, and what to do when one fails: the one place for timeouts, restarts,
retry budgets and their messages, for every role and every moment of a run.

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
- the event loops' calls (a segment, a rollout stream) are re-submitted by the loop that owns
  them, which reports each failure here (``failed``, then ``until_alive`` for the actor the
  call goes to next): counting, waiting, the warning and the giving-up line are the group's.

A call that *raised* is a real error and stops the run with one line; a call with no answer
within ``fault_tolerance.call_timeout_s`` stops the run, its checkpoints intact.
"""

from __future__ import annotations

import logging
import time

import ray
from ray.exceptions import GetTimeoutError, RayActorError, RayTaskError

from polish_dist.distributed.messages import LearnerRestarted
from polish_dist.errors import PolishError, first_line

log = logging.getLogger("polish_dist")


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


class ActorGroup:
    def __init__(self, actors: list, call_timeout_s: float, max_retries: int, role: str):
        self.actors = list(actors)
        self.call_timeout_s = call_timeout_s
        self.max_retries = max_retries
        self.role = role
        self._failures: dict = {}  # key -> failures so far (``failed``)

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
    def failed(self, key, where: str, exc: BaseException, again: str = "running it again"
               ) -> int:
        """A call of an event loop (a segment, a rollout stream) was lost: count it against
        ``key``'s budget, warn, and return how many times it failed; over the budget, the
        one-line error that stops the run."""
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
        deadline = time.time() + self.call_timeout_s
        while True:
            try:
                self.get(self.actors[index].pid.remote(), f"{self.role} {where}",
                         timeout=max(1.0, deadline - time.time()))
                return
            except RayActorError as exc:
                if exc.actor_init_failed:
                    raise PolishError(f"a {self.role} could not be constructed: "
                                      f"{first_line(exc)}") from None
                if time.time() > deadline:
                    raise PolishError(f"the {self.role} did not come back after {where} "
                                      "within fault_tolerance.call_timeout_s") from None
                time.sleep(0.2)

    def until_all_alive(self, where: str = "a restart") -> None:
        for index in range(len(self.actors)):
            self.until_alive(index, where)

    def wait_up(self) -> None:
        """Every actor constructed (imports, env), however often one is lost meanwhile."""
        self.until_all_alive("start-up")
