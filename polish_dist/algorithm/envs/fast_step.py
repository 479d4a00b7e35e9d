"""Observations, rewards and terminations of the paper's envs, computed for a batch in numpy.

Gymnasium spends ~40 us of Python per Hopper step on top of ~63 us of physics; the search steps
K children per expansion, so for these envs we run the physics in a lean loop of C calls and
compute what ``env.step`` would have returned here, for all K children at once. Each function
reproduces the gymnasium v5 code operation for operation (same order, same dtype), so the results
are bit-identical; ``tests/test_fast_step.py`` checks that against ``env.step``. Every other env
takes the generic path (gymnasium's own ``step`` per child).
"""

from __future__ import annotations

import numpy as np


class FastModel:
    """What one env family's ``step`` computes, given the batch of post-step physics."""

    needs_contact_forces = False

    def __init__(self, env):
        self.dt = env.dt

    def position_before(self, data) -> np.ndarray:
        """The position the env reads before it simulates (for its forward velocity)."""
        return np.array(data.qpos[0])

    def positions_before(self, physics: np.ndarray, derived: np.ndarray) -> np.ndarray:
        """``position_before`` of each of K states, from their snapshots (state vectors start
        with time, then qpos)."""
        return physics[:, 1].copy()

    def evaluate(self, before, qpos, qvel, xpos, cfrc, actions):
        raise NotImplementedError

    def _ctrl_cost(self, weight, actions):
        # A row-wise sum over the contiguous last axis adds in the same order as gymnasium's
        # np.sum over one action (tests compare the two bit for bit).
        return weight * np.sum(np.square(actions), axis=1)


class HopperWalker(FastModel):
    """Hopper-v5 and Walker2d-v5: forward velocity + healthy bonus - control cost."""

    def __init__(self, env, check_state_range: bool):
        super().__init__(env)
        self.w_forward = env._forward_reward_weight
        self.w_ctrl = env._ctrl_cost_weight
        self.healthy_reward = env._healthy_reward
        self.terminate_unhealthy = env._terminate_when_unhealthy
        self.z_range = env._healthy_z_range
        self.angle_range = env._healthy_angle_range
        self.state_range = env._healthy_state_range if check_state_range else None
        self.exclude_x = env._exclude_current_positions_from_observation

    def healthy(self, qpos, qvel):
        z, angle = qpos[:, 1], qpos[:, 2]
        ok = (self.z_range[0] < z) & (z < self.z_range[1])
        ok &= (self.angle_range[0] < angle) & (angle < self.angle_range[1])
        if self.state_range is not None:
            state = np.concatenate([qpos, qvel], axis=1)[:, 2:]
            lo, hi = self.state_range
            ok &= np.all((lo < state) & (state < hi), axis=1)
        return ok

    def evaluate(self, before, qpos, qvel, xpos, cfrc, actions):
        x_velocity = (qpos[:, 0] - before) / self.dt
        healthy = self.healthy(qpos, qvel)
        rewards = self.w_forward * x_velocity + healthy * self.healthy_reward
        rewards = rewards - self._ctrl_cost(self.w_ctrl, actions)
        terminated = ~healthy if self.terminate_unhealthy else np.zeros(len(qpos), dtype=bool)
        position = qpos[:, 1:] if self.exclude_x else qpos
        obs = np.concatenate([position, np.clip(qvel, -10, 10)], axis=1)
        return obs, rewards, terminated


class HalfCheetah(FastModel):
    def __init__(self, env):
        super().__init__(env)
        self.w_forward = env._forward_reward_weight
        self.w_ctrl = env._ctrl_cost_weight
        self.exclude_x = env._exclude_current_positions_from_observation

    def evaluate(self, before, qpos, qvel, xpos, cfrc, actions):
        x_velocity = (qpos[:, 0] - before) / self.dt
        rewards = self.w_forward * x_velocity - self._ctrl_cost(self.w_ctrl, actions)
        position = qpos[:, 1:] if self.exclude_x else qpos
        obs = np.concatenate([position, qvel], axis=1)
        return obs, rewards, np.zeros(len(qpos), dtype=bool)


class Ant(FastModel):
    """Ant-v5: the torso's xy velocity from ``xpos``, contact forces from ``cfrc_ext``."""

    needs_contact_forces = True

    def __init__(self, env):
        super().__init__(env)
        self.main_body = env.data.body(env._main_body).id
        self.w_forward = env._forward_reward_weight
        self.w_ctrl = env._ctrl_cost_weight
        self.w_contact = env._contact_cost_weight
        self.healthy_reward = env._healthy_reward
        self.terminate_unhealthy = env._terminate_when_unhealthy
        self.z_range = env._healthy_z_range
        self.force_range = env._contact_force_range
        self.exclude_xy = env._exclude_current_positions_from_observation
        self.include_cfrc = env._include_cfrc_ext_in_observation

    def position_before(self, data) -> np.ndarray:
        return data.xpos[self.main_body][:2].copy()

    def positions_before(self, physics: np.ndarray, derived: np.ndarray) -> np.ndarray:
        b = 3 * self.main_body  # derived rows start with xpos, flattened
        return derived[:, b : b + 2].copy()

    def evaluate(self, before, qpos, qvel, xpos, cfrc, actions):
        k = len(qpos)
        after = xpos.reshape(k, -1, 3)[:, self.main_body, :2]
        x_velocity = ((after - before) / self.dt)[:, 0]
        state = np.concatenate([qpos, qvel], axis=1)
        z = state[:, 2]
        healthy = np.isfinite(state).all(axis=1) & (self.z_range[0] <= z) & (z <= self.z_range[1])
        forces = np.clip(cfrc, *self.force_range)
        contact_cost = self.w_contact * np.sum(np.square(forces.reshape(k, -1)), axis=1)
        rewards = x_velocity * self.w_forward + healthy * self.healthy_reward
        rewards = rewards - (self._ctrl_cost(self.w_ctrl, actions) + contact_cost)
        terminated = ~healthy if self.terminate_unhealthy else np.zeros(k, dtype=bool)
        position = qpos[:, 2:] if self.exclude_xy else qpos
        parts = [position, qvel]
        if self.include_cfrc:
            parts.append(forces[:, 1:].reshape(k, -1))
        return np.concatenate(parts, axis=1), rewards, terminated


class InvertedPendulum(FastModel):
    def evaluate(self, before, qpos, qvel, xpos, cfrc, actions):
        obs = np.concatenate([qpos, qvel], axis=1)
        terminated = ~np.isfinite(obs).all(axis=1) | (np.abs(obs[:, 1]) > 0.2)
        return obs, (~terminated).astype(np.float64), terminated


def fast_model_for(env_id: str, env) -> FastModel | None:
    """The batched model for a known env class, or None (generic gymnasium path)."""
    from gymnasium.envs.mujoco import ant_v5, half_cheetah_v5, hopper_v5, inverted_pendulum_v5
    from gymnasium.envs.mujoco import walker2d_v5

    # Exact class checks: a subclass may override step().
    cls = type(env)
    if cls is hopper_v5.HopperEnv:
        return HopperWalker(env, check_state_range=True)
    if cls is walker2d_v5.Walker2dEnv:
        return HopperWalker(env, check_state_range=False)
    if cls is half_cheetah_v5.HalfCheetahEnv:
        return HalfCheetah(env)
    if cls is ant_v5.AntEnv:
        return Ant(env)
    if cls is inverted_pendulum_v5.InvertedPendulumEnv:
        return InvertedPendulum(env)
    return None
