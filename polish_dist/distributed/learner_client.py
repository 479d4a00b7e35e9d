"""The driver's side of the learner: its calls, and its recovery.

The learner holds state (weights, optimizer, aggregated data), so a restarted one is not the
run's: every stateful call carries the incarnation the driver knows, and a learner Ray
restarted since answers as a stranger. Either way (it died in the call, or before it), the
actor group waits for it, the last checkpoint's state (the one the iteration started from) is
put back, and the iteration's learning part runs again on the same data: every step of it is a
pure function of that state and data, so the result is the same.
"""

from __future__ import annotations

from pathlib import Path

from polish_dist.checkpoint import latest_checkpoint
from polish_dist.config import FaultToleranceConfig
from polish_dist.distributed.group import ActorGroup
from polish_dist.run_dir import checkpoint_state


class LearnerClient:
    def __init__(self, actor, fault_tolerance: FaultToleranceConfig, checkpoints: Path):
        self.actor = actor
        self.group = ActorGroup([actor], fault_tolerance, "learner")
        self.checkpoints = checkpoints
        self.incarnation: str | None = None  # known once it is up (``wait_up``)

    def wait_up(self) -> None:
        """The learner constructed (however often it is lost meanwhile), and its incarnation."""
        self.group.wait_up()
        self.incarnation = self.group.retrying("starting the learner", lambda: self.group.get(
            self.actor.incarnation.remote(), "starting the learner"))

    def prefetch(self, refs: list) -> None:
        """Finished calls' data objects, sent to the learner behind the search; not waited
        for: a learner lost meanwhile loses nothing, since training fetches what it lacks."""
        self.actor.prefetch.remote(refs)

    def call(self, method: str, *args, where: str):
        """``method(*args)`` for this incarnation; a lost or restarted learner raises (inside
        ``retrying``, that runs the part again)."""
        return self.group.get_stateful(
            getattr(self.actor, method).remote(*args, incarnation=self.incarnation), where)

    def publish(self, where: str, candidate: bool = False):
        """The weights the learner holds (``candidate``: its last trained ones, kept or
        undone), published for this incarnation: the object itself (the workers read it), once
        it is known to be this learner's."""
        method = self.actor.get_candidate_weights if candidate else self.actor.get_weights
        ref = method.remote(incarnation=self.incarnation)
        self.group.get_stateful(ref, where)
        return ref

    def retrying(self, where: str, work):
        """``work()``, run again after a restore whenever the learner is lost in it."""
        return self.group.retrying(where, work, on_restart=self._restore)

    def _restore(self) -> None:
        """A restarted learner gets the last checkpoint's state (its constructor read the
        newest one there was when it started, which may since have been superseded); without
        a checkpoint, the state it was constructed with is that."""
        ckpt = latest_checkpoint(self.checkpoints)
        if ckpt is not None:
            self.incarnation = self.group.get(
                self.actor.restore.remote(checkpoint_state(ckpt)[0]), "restoring the learner")
        else:
            self.incarnation = self.group.get(self.actor.incarnation.remote(),
                                              "restarting the learner")
