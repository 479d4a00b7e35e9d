"""What travels to the workers: the policy's parameters as numpy arrays and its frozen
observation normaliser. Plain numpy, so MCTS and rollout workers never import torch."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from polish_dist.algorithm.numpy_policy import NumpyPolicy


@dataclass
class ObsNormalizer:
    """VecNormalize's observation transform with its statistics frozen."""

    mean: np.ndarray
    var: np.ndarray
    clip: float = 10.0
    epsilon: float = 1e-8

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip, self.clip)

    def to_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "var": self.var.tolist(), "clip": self.clip,
                "epsilon": self.epsilon}

    @classmethod
    def from_dict(cls, d: dict) -> "ObsNormalizer":
        return cls(np.asarray(d["mean"], dtype=np.float64), np.asarray(d["var"], dtype=np.float64),
                   float(d["clip"]), float(d["epsilon"]))


@dataclass
class PolicyWeights:
    """What the learner publishes each iteration: numpy arrays plus what inference needs.

    Workers build their numpy inference path from it without touching torch."""

    state_dict: dict  # SB3 ActorCriticPolicy parameters as numpy arrays
    activation: str
    obs_norm: ObsNormalizer | None
    reward_scale: float
    version: int  # the iteration that produced these weights (0: the initial policy)

    def numpy_policy(self) -> NumpyPolicy:
        return NumpyPolicy.from_state_dict(self.state_dict, self.activation, self.obs_norm,
                                           self.reward_scale)
