"""Hooks into a run: logging elsewhere, monitoring, fault injection (``polish_dist.testing.live_faults``).

Every method is optional; each gets the driver, whose ``workers`` (MCTS), ``rollout_workers``
and ``learner`` are the Ray actor handles and ``pipeline.scheduler`` the current iteration's
segment scheduler.

``on_phase`` is called at the start of each moment of a run named in ``PHASES``, before that
phase's calls go out (``"search"`` and ``"fetch"``: right after the first of them did), so a
hook can act at a known moment rather than after a guessed delay (the fault tests kill a
process there)."""

from __future__ import annotations

# The moments of a run, in the order they come; every iteration runs "rollouts" to
# "checkpoint" (evaluation only on its cadence).
PHASES = ("start-up",     # the actors are being constructed
          "warm-up",      # each MCTS worker's one-step search
          "rollouts",     # the iteration's rollout streams are about to go out
          "search",       # the first segment call is out
          "fetch",        # the first finished calls' data is on its way to the learner
          "train",        # the learner's training call
          "broadcast",    # the candidate weights published
          "validation",   # the candidate against the policy in use
          "evaluation",   # the evaluation episodes
          "checkpoint")   # the iteration's checkpoint written
# The roles whose processes a run has (the driver aside).
ROLES = ("MCTS worker", "rollout worker", "learner")


class Callback:
    def on_start(self, driver) -> None: ...

    def on_phase(self, driver, phase: str, iteration: int) -> None: ...

    def on_rollouts_submitted(self, driver, iteration: int) -> None: ...

    def on_search_progress(self, driver, iteration: int, done: int, total: int) -> None: ...

    def on_train_start(self, driver, iteration: int) -> None: ...

    def on_iteration_end(self, driver, iteration: int, row: dict) -> None: ...
