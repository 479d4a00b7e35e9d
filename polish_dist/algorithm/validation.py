"""Keeping or undoing an update: a held-out check of the new policy on real episodes.

After training, the candidate policy's mean action runs validation episodes (reset seeds apart
from the evaluation's) and the update is kept only if it does at least as well as the policy
in use. Two ways to ask "as well as":

- ``paired`` (the default): each iteration draws fresh episodes (reset seeds ``seed +
  iteration * episodes + e``) and runs both the candidate and the policy in use on them; the
  update is kept when the mean of the per-episode differences (candidate - incumbent) is at
  least ``z`` standard errors of that mean: a one-sided paired test. The bar is the
  incumbent's score on today's draw, so it doesn't rise with lucky draws, and the pairing (same
  start states) takes the start states' spread out of the comparison. With z = 0 any update
  that does no worse on the draw is kept; measured on Walker2d and Ant (docs/results.md), that
  let updates through that fell in episodes the draw didn't contain, a random walk down, so
  the default asks for z = 1. A candidate whose returns equal the incumbent's on every
  episode (no difference, no spread) is kept: it changed nothing that the episodes show. A
  training call that handed back the policy it started from (``TrainStats.unchanged``: its
  weights, or a residual fit's epoch 0 while nothing was kept) is not checked at all: the driver and the reference loop skip
  the episodes, and the row has no verdict (``train/accepted`` empty, no validation steps).
- ``ratchet``: the same fixed episodes every iteration; an update must beat the best score
  kept so far. Each lucky update raises the bar that later ones must clear, so runs plateau
  (docs/results.md measures both).

A paired check can ask for a confirmation (``confirm`` episodes): an update that passes on its
draw runs both policies on ``confirm`` more fresh episodes and is kept only if it passes on all
of them pooled. A rare fall is what a 20-episode draw misses (docs/results.md: kept updates that
evaluate hundreds lower), and the extra episodes are paid only for updates about to be kept.
Each iteration's block of reset seeds is ``episodes + confirm`` long, so ``confirm: 0`` draws
exactly the episodes it always did. Measured on PPO under this gate (Walker2d, 5 seeds, 20
more): it kept half as many updates and the policy handed back was no better (docs/results.md).

Both cost real env steps (the episodes' lengths), counted in ``Verdict.env_steps``. The
episodes are run by a callable, so the reference loop (one process) and the driver (episodes
spread over Ray workers) share this decision.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

MODES = ("paired", "ratchet")

# run(policy, episodes, first_seed) -> [(return, length), ...]
RunEpisodes = Callable[[object, int, int], Sequence[tuple[float, int]]]


@dataclass(frozen=True)
class Verdict:
    kept: bool
    candidate: float  # the candidate's mean validation return
    incumbent: float  # what it was compared with (paired: the policy in use on the same draw)
    env_steps: int  # real env steps the check took
    bar: float | None  # ratchet: the score later updates must beat; paired: None
    episodes: int = 0  # the episodes each policy ran (paired: with the confirmation's, if run)


def paired_seed(seed: int, iteration: int, episodes: int) -> int:
    """The first reset seed of iteration ``iteration``'s draw (disjoint blocks per iteration)."""
    return seed + iteration * episodes


def _returns_and_steps(results: Sequence[tuple[float, int]]) -> tuple[np.ndarray, int]:
    """The episodes' returns, and the real env steps they took."""
    return (np.array([r for r, _ in results], dtype=np.float64),
            int(sum(n for _, n in results)))


def initial_bar(mode: str, run: RunEpisodes, policy, episodes: int, seed: int
                ) -> tuple[float | None, int]:
    """Before the first iteration: the ratchet's starting bar (the initial policy on the fixed
    episodes) and its env steps; paired mode needs none."""
    if mode != "ratchet" or not episodes:
        return None, 0
    returns, steps = _returns_and_steps(run(policy, episodes, seed))
    return float(returns.mean()), steps


def mean_and_standard_error(diffs) -> tuple[float, float]:
    """The mean of paired differences and its standard error (sample std / sqrt(n); nan with
    one difference): what ``paired_test`` compares, as the studies report it."""
    d = np.asarray(diffs, dtype=np.float64)
    se = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan")
    return float(d.mean()), se


def paired_test(candidate: np.ndarray, incumbent: np.ndarray, z: float) -> bool:
    """mean(d) >= z * std(d) / sqrt(n), d the per-episode differences (sample std); with no
    spread, mean(d) >= 0."""
    d = np.asarray(candidate, dtype=np.float64) - np.asarray(incumbent, dtype=np.float64)
    spread = d.std(ddof=1) if len(d) > 1 else 0.0
    return bool(d.mean() >= z * spread / np.sqrt(len(d)))


def validate(mode: str, run: RunEpisodes, candidate, incumbent, episodes: int, seed: int,
             iteration: int, bar: float | None, z: float = 1.0, confirm: int = 0) -> Verdict:
    """Whether the candidate replaces the incumbent (``bar``: the ratchet's current bar;
    ``z``: the paired test's standard errors; ``confirm``: paired only, the episodes more that
    an update passing on its draw must pass on too, pooled with the draw)."""
    if mode == "ratchet":
        if confirm:
            raise ValueError("a confirmation is a paired check's: ratchet has none")
        returns, steps = _returns_and_steps(run(candidate, episodes, seed))
        score = float(returns.mean())
        kept = score >= bar
        return Verdict(kept, score, bar, steps, score if kept else bar, episodes)
    if mode != "paired":
        raise ValueError(f"validation mode {mode!r}: must be one of {MODES}")
    first = paired_seed(seed, iteration, episodes + confirm)
    ours, theirs, steps = _both(run, candidate, incumbent, episodes, first)
    kept = paired_test(ours, theirs, z)
    if kept and confirm:  # (the same block's next seeds: fresh to both policies)
        more, also, more_steps = _both(run, candidate, incumbent, confirm, first + episodes)
        ours, theirs = np.concatenate([ours, more]), np.concatenate([theirs, also])
        steps += more_steps
        kept = paired_test(ours, theirs, z)
    return Verdict(kept, float(ours.mean()), float(theirs.mean()), steps, None, len(ours))


def _both(run: RunEpisodes, candidate, incumbent, count: int, first: int
          ) -> tuple[np.ndarray, np.ndarray, int]:
    """Both policies on the same ``count`` episodes from reset seed ``first``: their returns
    and the real env steps the two took."""
    ours, our_steps = _returns_and_steps(run(candidate, count, first))
    theirs, their_steps = _returns_and_steps(run(incumbent, count, first))
    return ours, theirs, our_steps + their_steps
