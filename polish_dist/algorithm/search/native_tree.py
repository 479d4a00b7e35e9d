"""The MCTS of ``mcts.py`` with its tree in arrays and its walk (selection and backup) in C.

With the per-node Q bounds the search's trees grow deep along their best line (a simulation
walks ~100 expanded nodes before it reaches a leaf), and the Python walk cost a quarter of the
search's time. Here each node is a row of (capacity, K) arrays, and ``_native.descend`` /
``_native.backup`` walk them in C, doing exactly the arithmetic of ``MCTS._select`` and
``MCTS.simulate``; expansions (sampling, the networks, the physics) stay in Python via
``MCTS._expansion``. ``tests/test_native.py`` checks the two searches give the same segments bit
for bit.
"""

from __future__ import annotations

import math

import numpy as np

from polish_dist.algorithm import native
from polish_dist.algorithm.envs.model import SnapshotModel
from polish_dist.algorithm.envs.snapshot_env import Snapshot
from polish_dist.algorithm.numpy_policy import NumpyPolicy
from polish_dist.algorithm.search.mcts import BACKUP_RULES, MCTS
from polish_dist.algorithm.search.settings import SearchConfig

# Node flags, as _native.c reads them.
TERMINATED, TRUNCATED, EXPANDED = 1, 2, 4
# Drop the Python objects (children's states) of nodes the search has moved past once this
# many nodes have them; below it the memory is small and the bookkeeping not worth its time.
RELEASE_AFTER = 1024


class NodeView:
    """One node of a ``NativeMCTS``, with the attributes ``MCTS`` reads off its ``Node``."""

    __slots__ = ("tree", "id")

    def __init__(self, tree: "NativeMCTS", node_id: int):
        self.tree = tree
        self.id = node_id

    @property
    def snapshot(self) -> Snapshot:
        return self.tree.snapshots[self.id]

    @property
    def obs(self) -> np.ndarray:
        return self.snapshot.obs

    @property
    def value(self) -> float:
        return float(self.tree.value[self.id])

    @property
    def terminated(self) -> bool:
        return bool(self.tree.flags[self.id] & TERMINATED)

    @property
    def truncated(self) -> bool:
        return bool(self.tree.flags[self.id] & TRUNCATED)

    @property
    def expanded(self) -> bool:
        return bool(self.tree.flags[self.id] & EXPANDED)

    @property
    def children(self):
        return self.tree.children[self.id]

    @property
    def actions(self) -> np.ndarray:
        return self.tree.actions[self.id]

    @property
    def prior_clean(self) -> np.ndarray:
        return self.tree.prior_clean[self.id]

    @property
    def n(self) -> np.ndarray:
        return self.tree.n[self.id]

    @property
    def q(self) -> np.ndarray:
        return self.tree.q[self.id]

    @property
    def w(self) -> np.ndarray:
        return self.tree.w[self.id]

    def set_prior(self, prior: np.ndarray, c_puct: float) -> None:
        t, i = self.tree, self.id
        t.c_prior[i] = c_puct * prior
        t.u[i] = t.c_prior[i] / np.sqrt(t.n[i])


class NativeMCTS(MCTS):
    """``MCTS``, the same search bit for bit, with the tree in arrays walked by the C kernel."""

    def __init__(self, env: SnapshotModel, policy: NumpyPolicy, settings: SearchConfig,
                 rng: np.random.Generator, capacity: int = 256):
        self._kernel = native.kernel()
        self.k = settings.num_actions
        self.bounds = np.array([math.inf, -math.inf])
        self.counts = np.zeros(1, dtype=np.int64)
        self._allocate(capacity)
        super().__init__(env, policy, settings, rng)
        # per node, Python objects: its state, the K children's states, its K actions, prior
        self.snapshots: dict[int, Snapshot] = {}
        self.children: dict[int, object] = {}
        self.actions: dict[int, np.ndarray] = {}
        self.prior_clean: dict[int, np.ndarray] = {}

    # The tree-wide Q bounds live in an array the kernel updates during backups.
    @property
    def q_min(self) -> float:
        return float(self.bounds[0])

    @q_min.setter
    def q_min(self, v: float) -> None:
        self.bounds[0] = v

    @property
    def q_max(self) -> float:
        return float(self.bounds[1])

    @q_max.setter
    def q_max(self, v: float) -> None:
        self.bounds[1] = v

    # ------------------------------------------------------------------ storage
    def _allocate(self, capacity: int) -> None:
        k, old = self.k, getattr(self, "q", None)
        fresh = {
            "q": np.zeros((capacity, k)), "u": np.zeros((capacity, k)),
            "n": np.zeros((capacity, k)), "w": np.zeros((capacity, k)),
            "c_prior": np.zeros((capacity, k)), "rewards": np.zeros((capacity, k)),
            "child_value": np.zeros((capacity, k)),
            "child": np.full((capacity, k), -1, dtype=np.int64),
            "cflags": np.zeros((capacity, k), dtype=np.int8),
            "n_total": np.zeros(capacity), "value": np.zeros(capacity),
            "flags": np.zeros(capacity, dtype=np.int8),
            "path_node": np.zeros(capacity, dtype=np.int64),
            "path_k": np.zeros(capacity, dtype=np.int64),
        }
        if old is not None:  # growing: keep every node
            used = int(self.counts[0])
            for name, array in fresh.items():
                array[:used] = getattr(self, name)[:used]
        for name, array in fresh.items():
            setattr(self, name, array)
        self.capacity = capacity
        a = native.address
        self._tree = self._kernel.make_tree(
            k, capacity, a(self.q), a(self.u), a(self.n), a(self.w), a(self.c_prior),
            a(self.rewards), a(self.child_value), a(self.child), a(self.cflags),
            a(self.n_total), a(self.value), a(self.flags), a(self.bounds), a(self.counts),
            a(self.path_node), a(self.path_k))

    def _ensure_room(self) -> None:
        """Room for one more node (a descent makes at most one)."""
        if self.counts[0] >= self.capacity:
            self._allocate(2 * self.capacity)

    def _new_node(self, value: float, flags: int) -> int:
        self._ensure_room()
        i = int(self.counts[0])
        self.counts[0] = i + 1
        self.value[i] = value
        self.flags[i] = flags
        return i

    def _child_id(self, parent: int, k: int) -> int:
        """Child ``k`` of ``parent``, made (with its state) if the search never selected it."""
        c = int(self.child[parent, k])
        if c < 0:
            c = self._new_node(self.child_value[parent, k], self.cflags[parent, k])
            self.child[parent, k] = c
        if c not in self.snapshots:
            self.snapshots[c] = self.children[parent].snapshot(k)
        return c

    # ------------------------------------------------------------------ tree building
    def set_root(self, snapshot: Snapshot) -> None:
        i = self._new_node(float(self.policy.value(snapshot.obs)), 0)
        self.snapshots[i] = snapshot
        self.root = NodeView(self, i)

    def expand(self, node: NodeView, centre: np.ndarray | None = None) -> float:
        actions, prior, children, values, q0 = self._expansion(node, centre)
        i, s = node.id, self.s
        self.actions[i] = actions
        self.prior_clean[i] = prior
        self.children[i] = children
        self.n[i] = 1.0
        self.n_total[i] = float(len(actions))
        self.w[i] = q0
        self.q[i] = q0
        node.set_prior(prior, s.c_puct)
        self.rewards[i] = children.rewards
        self.child_value[i] = values
        self.cflags[i] = (children.terminated * TERMINATED) | (children.truncated * TRUNCATED)
        self.flags[i] |= EXPANDED
        self._update_bounds(q0)
        return BACKUP_RULES[s.backup](q0, prior)

    # ------------------------------------------------------------------ one simulation
    def simulate(self) -> None:
        self._ensure_room()
        status, depth, leaf = self._kernel.descend(self._tree, self.root.id, self._per_node)
        if status == 0:  # terminated
            value = 0.0
        elif status == 1:  # at the time limit: its network value
            value = float(self.value[leaf])
        else:
            # the leaf's node exists (the descent made it); this gives it its state
            leaf = self._child_id(int(self.path_node[depth - 1]), int(self.path_k[depth - 1]))
            value = self.expand(NodeView(self, leaf))
        self._kernel.backup(self._tree, depth, value, self.policy.reward_scale,
                            self.s.discount)

    # ------------------------------------------------------------------ acting
    def advance(self, k: int) -> NodeView:
        self.root = NodeView(self, self._child_id(self.root.id, k))
        if len(self.children) > RELEASE_AFTER:
            self._release_outside(self.root.id)
        return self.root

    def _release_outside(self, root: int) -> None:
        """Forget the Python objects of nodes outside ``root``'s subtree (never visited again)."""
        keep, frontier = {root}, [root]
        while frontier:
            ids = self.child[frontier]
            frontier = [int(c) for c in ids[ids >= 0] if int(c) not in keep]
            keep.update(frontier)
        for table in (self.snapshots, self.children, self.actions, self.prior_clean):
            for i in [i for i in table if i not in keep]:
                del table[i]
