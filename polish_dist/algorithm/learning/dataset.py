"""The learner's data: search segments flattened into training rows (the target each root's
search evidence gives, GAE value targets along the search trajectory), and the policy's own
rollouts as rows for the value function and PPO."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FIELDS = ("obs", "target_mean", "target_std", "old_value", "value_target", "search_mean",
          "search_std")


def gae_targets(rewards, values, last_value, discount: float, lam: float) -> np.ndarray:
    """GAE(lambda) returns along one segment: advantages + values; bootstrapped from the state
    after the last step (``last_value``, 0 when the episode terminated)."""
    n = len(rewards)
    adv = np.zeros(n)
    next_value, running = last_value, 0.0
    for i in reversed(range(n)):
        delta = rewards[i] + discount * next_value - values[i]
        running = delta + discount * lam * running
        adv[i] = running
        next_value = values[i]
    return adv + values


@dataclass
class Dataset:
    obs: np.ndarray  # raw observations (the policy normalises)
    target_mean: np.ndarray
    target_std: np.ndarray
    old_value: np.ndarray  # network value at search time (for the value clip)
    value_target: np.ndarray
    # The searching policy's mean and std at each row: the trainer applies a target to the
    # policy being trained as a displacement (target_mean - search_mean, target_std /
    # search_std), so a target equal to the policy gives exactly zero gradient (no
    # float64/float32 round-off for Adam to amplify into a drift).
    search_mean: np.ndarray
    search_std: np.ndarray

    def __len__(self) -> int:
        return len(self.obs)

    @classmethod
    def from_segments(cls, segments, discount: float, gae_lambda: float, target=None,
                      low=None, high=None, only_better: bool = False) -> "Dataset":
        """Rows in the order of ``segments`` (the caller orders them by key, not by arrival).

        ``target``: a ``TargetSpec`` computing each root's target from the search's evidence
        (``low``/``high``: the action bounds); None keeps the paper's fitted target as
        ``run_segment`` computed it. ``only_better``: segments where the search did no better
        than the policy's mean action get the policy itself as target. Segments the search's guard
        rejected (``SegmentResult.accepted``) get it too."""
        from polish_dist.algorithm.learning.targets import search_target

        parts = {f: [] for f in FIELDS}
        for seg in segments:
            scaled = seg.rewards * seg.reward_scale
            parts["obs"].append(seg.obs)
            if target is None:
                mean, std = seg.target_mean, seg.target_std
            else:
                mean, std, _ = search_target(target, seg.actions, seg.visits, seg.q,
                                             seg.policy_mean, seg.policy_std, low, high,
                                             seg.taken_index)
            policy_std = np.broadcast_to(seg.policy_std, seg.policy_mean.shape)
            # a segment the guard rejected, or one the search did no better in: the policy
            if not seg.accepted or (only_better and not seg.segment_advantage > 0):
                mean, std = seg.policy_mean, policy_std
            parts["target_mean"].append(mean)
            parts["target_std"].append(std)
            parts["search_mean"].append(seg.policy_mean)
            parts["search_std"].append(policy_std)
            parts["old_value"].append(seg.value)
            parts["value_target"].append(
                gae_targets(scaled, seg.value, seg.last_value, discount, gae_lambda))
        if not segments:
            raise ValueError("no segments to build a dataset from")
        return cls(**{f: np.concatenate(v) for f, v in parts.items()})

    def concat(self, other: "Dataset") -> "Dataset":
        return Dataset(**{f: np.concatenate([getattr(self, f), getattr(other, f)]) for f in FIELDS})

    def to_dict(self) -> dict:
        return {f: getattr(self, f) for f in FIELDS}

    @classmethod
    def from_dict(cls, d: dict) -> "Dataset":
        d = dict(d)
        d.setdefault("search_mean", d["target_mean"])  # checkpoints written before the fields
        d.setdefault("search_std", d["target_std"])
        return cls(**{f: np.asarray(d[f]) for f in FIELDS})


ROLLOUT_FIELDS = ("obs", "actions", "old_log_prob", "advantage", "old_value", "value_target")


@dataclass
class RolloutData:
    """The policy's own rollouts (sampled actions) as rows: GAE advantages and value targets."""

    obs: np.ndarray
    actions: np.ndarray
    old_log_prob: np.ndarray
    advantage: np.ndarray
    old_value: np.ndarray
    value_target: np.ndarray

    def __len__(self) -> int:
        return len(self.obs)

    @classmethod
    def from_trajectories(cls, trajectories, reward_scale: float, discount: float,
                          gae_lambda: float) -> "RolloutData":
        parts = {f: [] for f in ROLLOUT_FIELDS}
        for tr in trajectories:
            target = gae_targets(tr.rewards * reward_scale, tr.values, tr.last_value, discount,
                                 gae_lambda)
            parts["obs"].append(tr.obs)
            parts["actions"].append(tr.actions)
            parts["old_log_prob"].append(tr.log_probs)
            parts["advantage"].append(target - tr.values)
            parts["old_value"].append(tr.values)
            parts["value_target"].append(target)
        if not trajectories:
            raise ValueError("no trajectories to build rollout data from")
        return cls(**{f: np.concatenate(v) for f, v in parts.items()})

    def to_dict(self) -> dict:
        return {f: getattr(self, f) for f in ROLLOUT_FIELDS}
