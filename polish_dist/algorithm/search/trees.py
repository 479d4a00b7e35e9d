"""Which tree a segment's search uses: the arrays walked in C (``native_tree.py``) when the
kernel is built, else the Python tree of ``mcts.py``; the same search, bit for bit
(tests/test_native.py). Its own module so that neither tree imports the other's user."""

from __future__ import annotations

import numpy as np

from polish_dist.algorithm import native
from polish_dist.algorithm.envs.model import SnapshotModel
from polish_dist.algorithm.numpy_policy import NumpyPolicy
from polish_dist.algorithm.search.mcts import MCTS
from polish_dist.algorithm.search.settings import SearchConfig


def search_tree(env: SnapshotModel, policy: NumpyPolicy, settings: SearchConfig,
                rng: np.random.Generator) -> MCTS:
    """The search for one segment."""
    if native.enabled():
        from polish_dist.algorithm.search.native_tree import NativeMCTS

        return NativeMCTS(env, policy, settings, rng)
    return MCTS(env, policy, settings, rng)
