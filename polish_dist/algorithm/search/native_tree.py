"""The MCTS of ``mcts.py`` with its walk (selection and backup) in C.

With the per-node Q bounds the search's trees grow deep along their best line (a simulation
walks ~100 expanded nodes before it reaches a leaf), and the Python walk cost a quarter of the
search's time. The tree is the same one (``MCTS``'s rows of (capacity, K) arrays), and
``_native.descend`` / ``_native.backup`` walk it in C, doing exactly the arithmetic of
``MCTS._select`` and ``MCTS.simulate``; expansions (sampling, the networks, the physics) stay in Python via
``MCTS._expansion``. ``tests/test_native.py`` checks the two searches give the same segments bit
for bit.
"""

from __future__ import annotations

import numpy as np

from polish_dist.algorithm import native
from polish_dist.algorithm.envs.model import SnapshotModel
from polish_dist.algorithm.numpy_policy import NumpyPolicy
from polish_dist.algorithm.search.mcts import MCTS, Node
from polish_dist.algorithm.search.settings import SearchConfig


class NativeMCTS(MCTS):
    """``MCTS``, the same search bit for bit, its tree walked by the C kernel."""

    def __init__(self, env: SnapshotModel, policy: NumpyPolicy, settings: SearchConfig,
                 rng: np.random.Generator, capacity: int = 256):
        self._kernel = native.kernel()
        super().__init__(env, policy, settings, rng, capacity)

    def _allocate(self, capacity: int) -> None:
        """The arrays, and the kernel's view of them (made again when they grow)."""
        super()._allocate(capacity)
        # the C descent's path (scratch: written afresh by every descent, so not kept)
        self.path_node = np.zeros(capacity, dtype=np.int64)
        self.path_k = np.zeros(capacity, dtype=np.int64)
        a = native.address
        self._tree = self._kernel.make_tree(
            self.k, capacity, a(self.q), a(self.u), a(self.n), a(self.w), a(self.c_prior),
            a(self.rewards), a(self.child_value), a(self.child), a(self.cflags),
            a(self.n_total), a(self.value), a(self.flags), a(self.bounds), a(self.counts),
            a(self.path_node), a(self.path_k))

    def simulate(self) -> None:
        self._ensure_room()
        status, depth, leaf = self._kernel.descend(self._tree, self.root.id, self._per_node)
        if status == 0:  # terminated
            value = 0.0
        elif status == 1:  # at the time limit: its network value
            value = float(self.value[leaf])
        else:
            # the leaf's node exists (the descent made it); this gives it its state
            leaf = self.child_id(int(self.path_node[depth - 1]), int(self.path_k[depth - 1]))
            value = self.expand(Node(self, leaf))
        self._kernel.backup(self._tree, depth, value, self.policy.reward_scale,
                            self.s.discount)
