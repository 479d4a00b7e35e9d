"""What an iteration's seeds are and when a run evaluates: the one rule that the reference loop
(``reference.py``) and the distributed run (``distributed/pipeline.py``, ``driver.py``) both
follow, so their equality (tests/test_run.py) rests on this code, not on two copies of it.

Seeds come from (run seed, purpose, iteration, trajectory, segment), never from which worker
runs a call or when, so results don't depend on the number of workers.
"""

from __future__ import annotations

from polish_dist.seeds import derive_seed


def rollout_seed(run_seed: int, iteration: int, trajectory: int) -> int:
    """The seed of iteration ``iteration``'s ``trajectory``-th rollout of the policy."""
    return derive_seed(run_seed, "rollout", iteration, trajectory)


def segment_seed(run_seed: int, iteration: int, trajectory: int, index: int) -> int:
    """The search's seed from that rollout's ``index``-th start state."""
    return derive_seed(run_seed, "segment", iteration, trajectory, index)


def evaluates(iteration: int, every: int, iterations: int) -> bool:
    """Whether the run evaluates after ``iteration``: every ``every``-th, and the last."""
    return iteration % every == 0 or iteration == iterations
