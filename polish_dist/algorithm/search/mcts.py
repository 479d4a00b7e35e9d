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


class Node:
    """A state in the tree. Its children's edge statistics live in arrays on the node."""

    __slots__ = ("snapshot", "value", "terminated", "truncated", "actions", "prior",
                 "prior_clean", "c_prior", "n", "n_total", "w", "q", "u", "children",
                 "child_value", "nodes")

    def __init__(self, snapshot: Snapshot, value: float, terminated: bool, truncated: bool):
        self.snapshot = snapshot
        self.value = value  # network V(s), 0 when terminated; in the policy's reward units
        self.terminated = terminated
        self.truncated = truncated
        self.children: Children | None = None  # set by expansion

    @property
    def expanded(self) -> bool:
        return self.children is not None

    @property
    def obs(self) -> np.ndarray:
        return self.snapshot.obs

    def set_prior(self, prior: np.ndarray, c_puct: float) -> None:
        self.prior = prior
        self.c_prior = c_puct * prior
        self.u = self.c_prior / np.sqrt(self.n)

    def child(self, k: int) -> "Node":
        node = self.nodes[k]
        if node is None:
            c = self.children
            node = Node(c.snapshot(k), float(self.child_value[k]), bool(c.terminated[k]),
                        bool(c.truncated[k]))
            self.nodes[k] = node
        return node


class MCTS:
    """One search tree, advanced step by step along the expert's own trajectory."""

    def __init__(self, env: SnapshotModel, policy: NumpyPolicy, settings: SearchConfig,
                 rng: np.random.Generator):
        self.env = env
        self.policy = policy
        self.s = settings
        self.rng = rng
        self.q_min = math.inf
        self.q_max = -math.inf
        self._per_node = settings.q_normalization == "node"
        # the std the search samples with: the policy's, floored at settings.sample_std
        self.std = np.maximum(policy.std, settings.sample_std)
        self.env_steps = 0  # every env step the search takes (all K children of each expansion)
        self.root: Node | None = None

    # ------------------------------------------------------------------ tree building
    def set_root(self, snapshot: Snapshot) -> None:
        value = float(self.policy.value(snapshot.obs))
        self.root = Node(snapshot, value, False, False)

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
        self.env_steps += len(actions)
        if s.rollout_steps > 0:  # what follows each child, on the simulator (leaf_rollouts.py)
            values, steps = leaf_values(self.env, self.policy, children, s.rollout_steps,
                                        s.discount)
            self.env_steps += steps
        else:
            values = self.policy.value(children.obs)
            values = np.where(children.terminated, 0.0, values)
        q0 = children.rewards * self.policy.reward_scale + s.discount * values
        return actions, prior, children, values, q0

    def expand(self, node: Node, centre: np.ndarray | None = None) -> float:
        """Sample K actions at ``node`` (around ``centre``, else the policy's mean), step and
        value all K children; return the node's value. Expanding an expanded node replaces its
        children (a refinement)."""
        actions, prior, children, values, q0 = self._expansion(node, centre)
        node.actions = actions
        node.prior_clean = prior
        node.n = np.ones(len(actions))
        node.n_total = float(len(actions))
        node.w = q0.copy()
        node.q = q0  # w / n, kept up to date by the backups
        node.set_prior(prior, self.s.c_puct)  # u = c * prior / sqrt(n), likewise
        node.children = children
        node.child_value = values
        node.nodes = [None] * len(actions)
        self._update_bounds(q0)
        return BACKUP_RULES[self.s.backup](q0, prior)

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

    def _select(self, node: Node) -> int:
        # UCT = (Q - q_min) / span + c * prior * sqrt(log n(s)) / sqrt(n(s,a)), with node.u
        # holding c * prior / sqrt(n(s,a)) so the hot loop does few array operations.
        q = node.q
        lo, hi = (q.min(), q.max()) if self._per_node else (self.q_min, self.q_max)
        score = node.u * math.sqrt(math.log(node.n_total)) + normalized_q(q, lo, hi)
        return int(score.argmax())

    def simulate(self) -> None:
        path: list[tuple[Node, int]] = []
        node = self.root
        while True:
            k = self._select(node)
            path.append((node, k))
            child = node.child(k)
            if child.terminated:
                value = 0.0
                break
            if child.truncated:
                value = child.value
                break
            if not child.expanded:
                value = self.expand(child)
                break
            node = child
        scale, gamma = self.policy.reward_scale, self.s.discount
        for parent, k in reversed(path):
            value = parent.children.rewards[k] * scale + gamma * value
            n = parent.n[k] + 1.0
            parent.n[k] = n
            parent.n_total += 1.0
            parent.w[k] += value
            q = parent.w[k] / n
            parent.q[k] = q
            parent.u[k] = parent.c_prior[k] / math.sqrt(n)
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
        self.root = self.root.child(k)
        return self.root

