"""The MCTS expert: prior-weighted UCT over K policy samples per node, value-network leaves.

Each node holds K actions sampled from pi(.|s) (the policy's own mean action among them), with a
prior over them from the policy's density, normalised to sum 1. Expanding a node steps all K
children in one batched call and values them in one network batch; that evaluation counts as
each child's first visit, n(s,a) = 1 with return r + discount * V(s'), so the paper's rule

    UCT(s,a) = Q(s,a) + c * prior(a|s) * sqrt(log n(s) / n(s,a))

is defined from the start (n(s) = sum of n(s,a)). Q is normalised to [0, 1] since MuJoCo rewards
are not in [0, 1]: by the node's own children's Q (``q_normalization: node``, the default), by
the Q values seen in the current step's search ("step"), or by every Q the tree has seen ("tree",
MuZero's; in a long segment those bounds only widen and squeeze every node's Q term, so prior
and noise steer the search; measured in docs/results.md). A simulation walks
down by UCT to a child that hasn't been expanded, expands it, and backs its value up the path
with the discount; terminated children are worth 0 and are never expanded; children at the time
limit are worth their network value. The root's prior is mixed with Dirichlet noise. The expert
acts with the most-visited action and keeps the chosen child's subtree for the next step.

With ``rollout_steps`` h > 0 a child's first value is h steps of the policy's mean action on the
simulator plus V there (``leaf_rollouts.py``) instead of V alone; with ``simulations: 0`` as
well, the root's K children are expanded and the best of them taken: the rollout algorithm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from polish_dist.algorithm.envs.model import SnapshotModel
from polish_dist.algorithm.envs.snapshot_env import Children, Snapshot
from polish_dist.algorithm.learning.targets import q_weights
from polish_dist.algorithm.numpy_policy import NumpyPolicy
from polish_dist.algorithm.search.leaf_rollouts import leaf_values
from polish_dist.algorithm.search.settings import SearchConfig
from polish_dist.errors import EnvError


def max_backup(q: np.ndarray, prior: np.ndarray) -> float:
    """A new node's value: the best of its children's r + discount * V (the authors' max_q)."""
    return float(q.max())


def mean_backup(q: np.ndarray, prior: np.ndarray) -> float:
    """A new node's value: the prior-weighted mean of its children's r + discount * V."""
    return float(np.dot(prior, q))


# search.backup's names (settings.BACKUPS) and what each computes
BACKUP_RULES = {"max": max_backup, "mean": mean_backup}


def normalized_q(q: np.ndarray, lo: float, hi: float) -> np.ndarray | float:
    """Q mapped onto [0, 1] by the bounds (0 where they coincide: no information)."""
    span = hi - lo
    return (q - lo) * (1.0 / span) if span > 0 else 0.0


@dataclass(frozen=True)
class SearchResult:
    """What one step's search leaves at the root: everything a target or a metric needs."""

    obs: np.ndarray  # the root's observation
    actions: np.ndarray  # (K, act_dim) the searched actions, as sampled
    visits: np.ndarray  # (K,) simulations through each (the expansion's visit not counted)
    q: np.ndarray  # (K,) mean return through each, in value units
    root_value: float  # the visit-weighted Q: the search's value of the root
    value: float  # the network's V of the root
    chosen: int  # the action the expert takes
    reward: float  # its raw reward


# Node flags (``_native.c`` reads them too).
TERMINATED, TRUNCATED, EXPANDED = 1, 2, 4
# Drop the Python objects (children's states) of nodes the search has moved past once this
# many nodes have them; below it the memory is small and the bookkeeping not worth its time.
RELEASE_AFTER = 1024


class Node:
    """A state in the tree: row ``id`` of its tree's arrays (its children's edge statistics,
    one column per action) and its Python objects (its state, its children's states)."""

    __slots__ = ("tree", "id")

    def __init__(self, tree: "MCTS", node_id: int):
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
        """Network V(s), 0 when terminated; in the policy's reward units."""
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
    def children(self) -> Children:
        return self.tree.children[self.id]

    @property
    def actions(self) -> np.ndarray:
        return self.tree.actions[self.id]

    @property
    def prior_clean(self) -> np.ndarray:
        return self.tree.prior_clean[self.id]

    @property
    def child_value(self) -> np.ndarray:
        return self.tree.child_value[self.id]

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
        t.u[i] = t.c_prior[i] / np.sqrt(t.n[i])  # c * prior / sqrt(n), kept up by backups

    def child(self, k: int) -> "Node":
        """Child ``k`` (made, with its state, the first time it is asked for)."""
        return Node(self.tree, self.tree.child_id(self.id, k))


class MCTS:
    """One search tree, advanced step by step along the expert's own trajectory."""

    def __init__(self, env: SnapshotModel, policy: NumpyPolicy, settings: SearchConfig,
                 rng: np.random.Generator, capacity: int = 256):
        if settings.smooth_samples and not hasattr(env, "perturbed"):
            raise EnvError(f"search.smooth_samples = {settings.smooth_samples}: "
                           f"{type(env).__name__} has no simulator state to perturb")
        self.env = env
        self.policy = policy
        self.s = settings
        self.rng = rng
        self.k = settings.num_actions
        self.bounds = np.array([math.inf, -math.inf])  # the tree-wide Q bounds
        self.counts = np.zeros(1, dtype=np.int64)  # nodes made
        self._allocate(capacity)
        # per node, Python objects: its state, the K children's states, its K actions, prior
        self.snapshots: dict[int, Snapshot] = {}
        self.children: dict[int, Children] = {}
        self.actions: dict[int, np.ndarray] = {}
        self.prior_clean: dict[int, np.ndarray] = {}
        self._per_node = settings.q_normalization == "node"
        # the std the search samples with: the policy's, floored at settings.sample_std
        self.std = np.maximum(policy.std, settings.sample_std)
        self.env_steps = 0  # every env step the search takes (all K children of each expansion)
        self.root: Node | None = None

    # The tree-wide Q bounds live in an array (the C walk updates it during backups).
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
        """One row per node of (capacity, K) arrays; growing keeps every node."""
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
        }
        if old is not None:
            used = int(self.counts[0])
            for name, array in fresh.items():
                array[:used] = getattr(self, name)[:used]
        for name, array in fresh.items():
            setattr(self, name, array)
        self.capacity = capacity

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

    def child_id(self, parent: int, k: int) -> int:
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
        self.root = Node(self, i)

    def _expansion(self, node, centre: np.ndarray | None = None) -> tuple:
        """Sample K actions at ``node`` (around ``centre``, else the policy's mean), step and
        value all K children: (actions, prior, children, values, q0), with q0 = r + discount *
        V(child) the children's first visit."""
        s = self.s
        mean = self.policy.mean(node.obs) if centre is None else centre
        n_sampled = s.num_actions - 1 if s.include_policy_action else s.num_actions
        actions = self.policy.sample(mean, n_sampled, self.rng, s.antithetic, std=self.std)
        if s.include_policy_action:
            actions = np.vstack([mean[None, :], actions])
        logp = self.policy.log_prob(actions, mean, std=self.std)
        prior = np.exp(logp - logp.max())
        prior /= prior.sum()

        children = self.env.expand(node.snapshot, actions)
        values, q0 = self._first_values(children)
        if s.smooth_samples:  # the same K actions from nearby copies of the state
            total = q0.copy()
            for _ in range(s.smooth_samples):
                near = self.env.perturbed(node.snapshot, s.smooth_scale, self.rng)
                total += self._first_values(self.env.expand(near, actions))[1]
            q0 = total / (1 + s.smooth_samples)
        return actions, prior, children, values, q0

    def _first_values(self, children: Children) -> tuple[np.ndarray, np.ndarray]:
        """Each child's value (an h-step rollout plus V, or V alone; 0 where it terminated)
        and q0 = r + discount * value; the steps taken are counted."""
        s = self.s
        self.env_steps += len(children)
        if s.rollout_steps > 0:  # what follows each child, on the simulator (leaf_rollouts.py)
            values, steps = leaf_values(self.env, self.policy, children, s.rollout_steps,
                                        s.discount)
            self.env_steps += steps
        else:
            values = self.policy.value(children.obs)
            values = np.where(children.terminated, 0.0, values)
        return values, children.rewards * self.policy.reward_scale + s.discount * values

    def expand(self, node: Node, centre: np.ndarray | None = None) -> float:
        """Sample K actions at ``node`` (around ``centre``, else the policy's mean), step and
        value all K children; return the node's value. Expanding an expanded node replaces its
        children (a refinement)."""
        actions, prior, children, values, q0 = self._expansion(node, centre)
        i, s = node.id, self.s
        self.actions[i] = actions
        self.prior_clean[i] = prior
        self.children[i] = children
        self.n[i] = 1.0
        self.n_total[i] = float(len(actions))
        self.w[i] = q0
        self.q[i] = q0  # w / n, kept up to date by the backups
        node.set_prior(prior, s.c_puct)
        self.rewards[i] = children.rewards
        self.child_value[i] = values
        self.cflags[i] = (children.terminated * TERMINATED) | (children.truncated * TRUNCATED)
        self.child[i] = -1  # (a refinement's new children are new nodes)
        self.flags[i] |= EXPANDED
        self._update_bounds(q0)
        return BACKUP_RULES[s.backup](q0, prior)

    def add_root_noise(self) -> None:
        s, root = self.s, self.root
        if s.dirichlet_weight > 0 and root.expanded:
            noise = self.rng.dirichlet(np.full(len(root.prior_clean), s.dirichlet_alpha))
            root.set_prior((1 - s.dirichlet_weight) * root.prior_clean
                           + s.dirichlet_weight * noise, s.c_puct)

    # ------------------------------------------------------------------ one simulation
    def _update_bounds(self, q: np.ndarray) -> None:
        lo, hi = float(q.min()), float(q.max())
        if lo < self.q_min:
            self.q_min = lo
        if hi > self.q_max:
            self.q_max = hi

    def _select(self, i: int) -> int:
        # UCT = (Q - q_min) / span + c * prior * sqrt(log n(s)) / sqrt(n(s,a)), with u holding
        # c * prior / sqrt(n(s,a)) so the hot loop does few array operations.
        q = self.q[i]
        lo, hi = (q.min(), q.max()) if self._per_node else (self.q_min, self.q_max)
        score = self.u[i] * math.sqrt(math.log(self.n_total[i])) + normalized_q(q, lo, hi)
        return int(score.argmax())

    def simulate(self) -> None:
        """Walk down by UCT to a leaf, value it, back the value up the path (``NativeMCTS``
        does the same walk in C)."""
        path: list[tuple[int, int]] = []
        i = self.root.id
        while True:
            k = self._select(i)
            path.append((i, k))
            c = self.child_id(i, k)
            if self.flags[c] & TERMINATED:
                value = 0.0
                break
            if self.flags[c] & TRUNCATED:
                value = float(self.value[c])
                break
            if not self.flags[c] & EXPANDED:
                value = self.expand(Node(self, c))
                break
            i = c
        scale, gamma = self.policy.reward_scale, self.s.discount
        for i, k in reversed(path):
            value = self.rewards[i, k] * scale + gamma * value
            n = self.n[i, k] + 1.0
            self.n[i, k] = n
            self.n_total[i] += 1.0
            self.w[i, k] += value
            q = self.w[i, k] / n
            self.q[i, k] = q
            self.u[i, k] = self.c_prior[i, k] / math.sqrt(n)
            if q < self.q_min:
                self.q_min = q
            if q > self.q_max:
                self.q_max = q

    # ------------------------------------------------------------------ acting
    def step(self) -> SearchResult:
        """One step of the expert: search at the root, choose its action (``advance`` then
        moves the root there)."""
        self.search()
        root, k = self.root, self.best_action_index()
        return SearchResult(root.obs, root.actions, root.n - 1.0, root.q.copy(),
                            float(root.w.sum() / root.n.sum()), root.value, k,
                            float(root.children.rewards[k]))

    def search(self) -> None:
        """Expand the root if needed, noise its prior, run the step's simulations."""
        if self.s.q_normalization == "step":  # bounds from this step's search only
            self.q_min, self.q_max = math.inf, -math.inf
            if self.root.expanded:
                self._update_bounds(self.root.q)
        if not self.root.expanded:
            self.expand(self.root)
            for _ in range(self.s.refinements):
                self.expand(self.root, self.refined_centre())
        self.add_root_noise()
        for _ in range(self.s.simulations):
            self.simulate()

    def refined_centre(self) -> np.ndarray:
        """The Q-weighted mean of the root's K actions (as sampled): the next draw's centre."""
        root = self.root
        w = q_weights(root.q, self.s.refine_temperature)
        return w @ root.actions

    def best_action_index(self) -> int:
        root = self.root
        if self.s.acting == "q":
            # The best mean return among the children searched at least half as often as the
            # most visited one (a single-visit Q is one value-network guess).
            eligible = root.n >= 0.5 * root.n.max()
            return int(np.where(eligible, root.q, -np.inf).argmax())
        # Most visits; ties broken by the higher mean return.
        order = np.lexsort((root.q, root.n))
        return int(order[-1])

    def advance(self, k: int) -> Node:
        """Make child ``k`` the root (its subtree is kept); the rest of the tree is dropped."""
        self.root = Node(self, self.child_id(self.root.id, k))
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
