"""Whole episodes of a policy on the rollout workers: what validation and evaluation run.

An ``Episodes`` is called as validation's ``run_episodes`` (``algorithm/validation.py`` takes
any such callable: the reference loop passes one that runs in-process), and ``evaluate`` is the
evaluation every figure reads: ``eval.episodes`` episodes from the same reset seeds every time.
"""

from __future__ import annotations

import numpy as np

from polish_dist.config import EvalConfig
from polish_dist.distributed.group import ActorGroup


class Episodes:
    def __init__(self, rollouts: ActorGroup):
        self.rollouts = rollouts

    def __call__(self, weights_ref, episodes: int, seed: int, deterministic: bool = True
                 ) -> list[tuple[float, int]]:
        """(return, length) of ``episodes`` episodes from reset(seed + e), spread over the
        rollout workers (re-run whole if one dies: each is a pure function of its seed)."""
        chunks = [ch for ch in np.array_split(np.arange(episodes), len(self.rollouts)) if len(ch)]
        parts = self.rollouts.call_all(
            "episodes", [(weights_ref, len(ch), seed + int(ch[0]), deterministic)
                         for ch in chunks], where="an evaluation")
        return [r for part in parts for r in part]

    def evaluate(self, weights_ref, e: EvalConfig) -> tuple[float, float]:
        """Mean and std of the mean action's return (nan, nan without evaluation episodes)."""
        if e.episodes == 0:
            return float("nan"), float("nan")
        returns = [r for r, _ in self(weights_ref, e.episodes, e.seed)]
        return float(np.mean(returns)), float(np.std(returns))
