"""Hooks into a run: logging elsewhere, monitoring, fault injection (``polish_dist.testing.live_faults``).

Every method is optional; each gets the driver, whose ``workers`` (MCTS), ``rollout_workers``
and ``learner`` are the Ray actor handles and ``pipeline.scheduler`` the current iteration's
segment scheduler."""

from __future__ import annotations


class Callback:
    def on_start(self, driver) -> None: ...

    def on_rollouts_submitted(self, driver, iteration: int) -> None: ...

    def on_search_progress(self, driver, iteration: int, done: int, total: int) -> None: ...

    def on_train_start(self, driver, iteration: int) -> None: ...

    def on_iteration_end(self, driver, iteration: int, row: dict) -> None: ...
