"""Actors of one role, and what to do when one fails: the one place for timeouts, restarts and
retries of calls other than segments (whose re-runs the segment scheduler owns).

Actors are created with ``max_restarts=-1``: Ray brings a dead one back. A call that dies
with its actor is submitted again once the actor answers (after an optional ``on_restart``
that puts state back, e.g. the learner's last checkpoint); a call that *raised* is a real
error and stops the run with one line; a call with no answer within ``run.call_timeout_s``
stops the run, its checkpoints intact.
"""

from __future__ import annotations

import logging
import time

import ray
from ray.exceptions import GetTimeoutError, RayActorError, RayTaskError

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


class ActorGroup:
    def __init__(self, actors: list, call_timeout_s: float, max_retries: int, role: str):
        self.actors = list(actors)
        self.call_timeout_s = call_timeout_s
        self.max_retries = max_retries
        self.role = role

    def __len__(self) -> int:
        return len(self.actors)

    def __getitem__(self, index: int):
        return self.actors[index]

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
            raise PolishError(f"{where}: no answer within run.call_timeout_s = {timeout:g}s; "
                              "the run stops (its checkpoints are intact)") from None

    def call(self, method: str, *args, index: int = 0, where: str | None = None,
             on_restart=None):
        """``actor.method(*args)`` and its result, submitted again if the actor dies (after it
        is back and ``on_restart(actor)`` ran)."""
        where = where or f"{self.role}.{method}"
        for attempt in range(self.max_retries + 1):
            actor = self.actors[index]
            try:
                return self.get(getattr(actor, method).remote(*args), where)
            except RayActorError:
                if attempt == self.max_retries:
                    raise PolishError(f"{where}: the {self.role} died {attempt + 1} times; "
                                      f"giving up (run.max_retries = {self.max_retries})") from None
                log.warning("%s died during %s; calling again once it is back", self.role, where)
                self.until_alive(index)
                if on_restart is not None:
                    on_restart(actor)

    def call_all(self, method: str, args: list[tuple], where: str | None = None) -> list:
        """``method(*args[i])`` on actor ``i % len``, all at once; if one of them dies, the
        whole set again (the calls are pure functions of their arguments)."""
        where = where or f"{self.role}.{method}"
        for attempt in range(self.max_retries + 1):
            refs = [getattr(self.actors[i % len(self.actors)], method).remote(*a)
                    for i, a in enumerate(args)]
            try:
                return self.get(refs, where)
            except RayActorError:
                if attempt == self.max_retries:
                    raise PolishError(f"{where}: a {self.role} died {attempt + 1} times; "
                                      f"giving up (run.max_retries = {self.max_retries})") from None
                log.warning("a %s died during %s; running the calls again", self.role, where)

    def restart(self, index: int) -> None:
        """Kill the actor (a hung one); Ray starts it again."""
        ray.kill(self.actors[index], no_restart=False)

    def until_alive(self, index: int) -> None:
        """Wait for a restarting actor to answer again (at most run.call_timeout_s)."""
        deadline = time.time() + self.call_timeout_s
        while True:
            try:
                self.get(self.actors[index].pid.remote(), f"{self.role} restart")
                return
            except RayActorError:
                if time.time() > deadline:
                    raise PolishError(f"the {self.role} did not come back after a restart "
                                      "within run.call_timeout_s") from None
                time.sleep(0.5)
