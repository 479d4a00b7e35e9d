"""The search expert's settings; defaults are the POLISH authors' (google-research ``polish/``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from polish_dist.errors import need as check

BACKUPS = ("max", "mean")
Q_NORMALIZATIONS = ("tree", "step", "node")
ACTING = ("visits", "q")
GUARDS = ("none", "return_to_go")


@dataclass(frozen=True)
class SearchConfig:
    num_actions: int = 32  # K actions sampled from the policy at each node
    # New simulations per step taken. 0: the root's K children are expanded and valued, and the
    # expert takes the best of them (with rollout_steps > 0, the rollout algorithm).
    simulations: int = 8
    c_puct: float = 2.0  # weight of the prior-weighted exploration term
    dirichlet_alpha: float = 1.75  # root noise concentration
    dirichlet_weight: float = 0.5  # root prior = (1 - w) * prior + w * Dirichlet noise
    discount: float = 0.99
    # A node's value when it is expanded: the best ("max", the authors' max_q) or the
    # prior-weighted mean ("mean") of its children's r + discount * V(child).
    backup: str = "max"
    # Which Q values map a node's Q onto [0, 1] in the UCT rule: every Q the tree has seen
    # ("tree", MuZero's and our first version's: the bounds only ever widen, so late in a long
    # segment the Q term of every node is squeezed and prior and noise steer), the Q values
    # seen during the current step's search ("step"), or the node's own children ("node").
    q_normalization: str = "node"
    # The action the expert takes: the most visited ("visits", the paper's; ties broken by Q)
    # or the highest mean return among the most visited half ("q").
    acting: str = "visits"
    # Every node's K actions include the policy's own (mean) action, so the search can always
    # fall back on what the policy would have done.
    include_policy_action: bool = True
    # Sample the K actions in antithetic pairs (mean + e, mean - e): each is still a draw from
    # the policy, but their plain average is the policy's mean, so the fitted target moves away
    # from the policy only where the visit counts do, not by the noise of K random draws.
    antithetic: bool = True
    # A floor on the std of the K actions the search samples (and on its prior's), in action
    # units. A PPO policy trained long enough has a std of ~0.1 on actions in [-1, 1]; samples
    # that close to its mean lead to states the search can't tell apart, so it finds nothing
    # the mean action doesn't do (measured in docs/results.md). 0: the policy's own std.
    sample_std: float = 0.0
    # h: a child is valued by h steps of the policy's mean action on the simulator plus V at
    # the end (0 if it falls), instead of by V alone (0, the authors'). V of a PPO policy is
    # accurate only near its own actions; the rollout sees the falls it misses (docs/results.md).
    rollout_steps: int = 0
    # Keep a segment's search only where it does at least as well as the policy's mean action
    # from the same start by return-to-go (the segment, then the mean action to T; exact on the
    # simulator, ~2(T - s) steps): "return_to_go". Else the segment's target is the policy
    # itself. "none": every segment's search is kept (the authors').
    guard: str = "none"
    # Refinements of the root's K candidates before acting (MPPI / CEM's iterated sampling):
    # each re-draws the K around the previous draw's Q-weighted mean (softmax((Q - max Q) /
    # (refine_temperature * std Q)), the centre itself among them), so the root's final draw,
    # and the target fitted to it, sit near an optimised action rather than around the
    # policy's mean with the best of K random draws picked. 0: one draw (the authors').
    # Measured for learnability in docs/results.md. Costs (1 + refinements) root expansions.
    refinements: int = 0
    refine_temperature: float = 1.0
    # Score each of the K candidates over the state's neighbourhood as well as at the state:
    # its Q is the mean over the exact state and ``smooth_samples`` copies of it with
    # N(0, smooth_scale^2) added to every qpos and qvel, the same copies for all K (common random
    # numbers: a candidate wins by what holds across them). On Ant the best of K at one exact
    # state is partly a property of that state's exact contacts, which no network seeing the
    # observation can fit (docs/results.md). The expert still steps from the exact state.
    # 0: the exact state alone. Costs (1 + smooth_samples) expansions per expansion.
    smooth_samples: int = 0
    smooth_scale: float = 1e-3

    def __post_init__(self):
        def need(ok: bool, key: str, why: str):
            check(ok, f"search.{key}", getattr(self, key), why)

        need(isinstance(self.num_actions, int) and self.num_actions >= 1, "num_actions",
             "must be an integer >= 1")
        need(isinstance(self.simulations, int) and self.simulations >= 0, "simulations",
             "must be an integer >= 0")
        need(isinstance(self.rollout_steps, int) and self.rollout_steps >= 0, "rollout_steps",
             "must be an integer >= 0")
        need(isinstance(self.refinements, int) and self.refinements >= 0, "refinements",
             "must be an integer >= 0")
        need(self.refine_temperature > 0, "refine_temperature", "must be > 0")
        need(isinstance(self.smooth_samples, int) and self.smooth_samples >= 0,
             "smooth_samples", "must be an integer >= 0")
        need(self.smooth_scale > 0, "smooth_scale", "must be > 0")
        need(self.guard in GUARDS, "guard", f"must be one of {GUARDS}")
        need(self.c_puct >= 0, "c_puct", "must be >= 0")
        need(self.dirichlet_alpha > 0, "dirichlet_alpha", "must be > 0")
        need(0 <= self.dirichlet_weight <= 1, "dirichlet_weight", "must be in [0, 1]")
        need(0 < self.discount <= 1, "discount", "must be in (0, 1]")
        need(self.backup in BACKUPS, "backup", f"must be one of {BACKUPS}")
        need(self.q_normalization in Q_NORMALIZATIONS, "q_normalization",
             f"must be one of {Q_NORMALIZATIONS}")
        need(self.acting in ACTING, "acting", f"must be one of {ACTING}")
        need(self.sample_std >= 0, "sample_std", "must be >= 0")

    def to_dict(self) -> dict:
        return asdict(self)
