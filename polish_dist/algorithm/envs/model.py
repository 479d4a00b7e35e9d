"""What the search and the rollouts need of an environment: a model they can snapshot.

``SnapshotEnv`` (real MuJoCo physics) and ``EmulatedEnv`` (the benchmark's calibrated wait)
both satisfy it; the search, segments and rollouts are written against it alone.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from polish_dist.algorithm.envs.snapshot_env import Children, Snapshot, StepResult


@runtime_checkable
class SnapshotModel(Protocol):
    env_id: str
    max_episode_steps: int
    observation_space: object
    action_space: object

    @property
    def obs_dim(self) -> int: ...

    @property
    def act_dim(self) -> int: ...

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start an episode; its first observation."""

    def step(self, action: np.ndarray) -> StepResult:
        """One step from the current state (the action clipped to the bounds)."""

    def snapshot(self) -> Snapshot:
        """Everything needed to put an env of the same id back in the current state."""

    def restore(self, snap: Snapshot) -> np.ndarray:
        """Put the env in ``snap``'s state; its observation."""

    def expand(self, parent: Snapshot, actions: np.ndarray) -> Children:
        """Step each of K actions from ``parent``: the K children of a tree node."""

    def step_states(self, physics: np.ndarray, derived: np.ndarray, steps: int,
                    actions: np.ndarray) -> Children:
        """Step K states (rows of snapshot physics and derived arrays) with one action each:
        K rollouts advanced in lockstep."""
