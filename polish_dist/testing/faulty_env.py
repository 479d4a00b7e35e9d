"""An env that misbehaves on cue, to see what a run does then (no Ray here).

``gym.make("polish_dist.testing:FaultyHopper-v0", nan_obs_after_time=0.05)`` is Hopper-v5 whose
observations (or rewards) turn NaN once the simulated time passes a threshold. The trigger is
the physics time, which snapshots carry, so it fires identically in rollouts and in searches,
on any worker.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.envs.mujoco.hopper_v5 import HopperEnv


class FaultyHopper(HopperEnv):
    def __init__(self, nan_obs_after_time: float | None = None,
                 nan_reward_after_time: float | None = None, **kwargs):
        super().__init__(**kwargs)
        self.nan_obs_after_time = nan_obs_after_time
        self.nan_reward_after_time = nan_reward_after_time

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        t = self.data.time
        if self.nan_obs_after_time is not None and t >= self.nan_obs_after_time:
            obs = obs.copy()
            obs[0] = np.nan
        if self.nan_reward_after_time is not None and t >= self.nan_reward_after_time:
            reward = float("nan")
        return obs, reward, terminated, truncated, info


if "FaultyHopper-v0" not in gym.registry:
    gym.register("FaultyHopper-v0", entry_point=FaultyHopper, max_episode_steps=1000)
