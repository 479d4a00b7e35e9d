"""An env whose physics is replaced by a calibrated wait, for emulating a cluster on 2 cores.

It has the real env's id, spaces and time limit, and cheap synthetic dynamics (a fixed random
nonlinear map), so the search, the tree, the networks, the snapshots, Ray's scheduling, object
transfers and weight broadcasts all run for real; only the MuJoCo step is replaced by sleeping
for ``step_seconds`` per env step (one sleep per batch of K children). Sleeping uses no CPU, so
32 emulated MCTS workers fit on 2 cores.

``calibrate_step_seconds`` measures the real physics cost per env step on this machine.
"""

from __future__ import annotations

import time
import zlib

import mujoco
import numpy as np

from polish_dist.algorithm.envs.snapshot_env import STATE_SPEC, Children, Snapshot, SnapshotEnv, StepResult


class _Clock:
    """Sleeps to a running deadline, so oversleeping one call is paid back by the next."""

    def __init__(self):
        self.deadline = 0.0

    def wait(self, seconds: float) -> None:
        now = time.perf_counter()
        self.deadline = max(self.deadline, now) + seconds
        delay = self.deadline - now
        if delay > 0:
            time.sleep(delay)


class EmulatedEnv:
    fast_model = None

    def __init__(self, env_id: str, env_kwargs: dict | None = None,
                 max_episode_steps: int | None = None, step_seconds: float = 2e-4):
        real = SnapshotEnv(env_id, env_kwargs, max_episode_steps)
        self.env_id = env_id
        self.observation_space = real.observation_space
        self.action_space = real.action_space
        self.max_episode_steps = real.max_episode_steps
        self.frame_skip = real.frame_skip
        self.obs_dim, self.act_dim = real.obs_dim, real.act_dim
        self.step_seconds = float(step_seconds)
        real.close()
        self._low = self.action_space.low.astype(np.float64)
        self._high = self.action_space.high.astype(np.float64)
        rng = np.random.default_rng(zlib.crc32(env_id.encode()))
        self._a = rng.normal(size=(self.obs_dim, self.obs_dim)) / np.sqrt(self.obs_dim)
        self._b = rng.normal(size=(self.act_dim, self.obs_dim)) / np.sqrt(self.act_dim)
        self._w = rng.normal(size=self.act_dim)
        self._clock = _Clock()
        self.steps = 0
        self._x = np.zeros(self.obs_dim)

    def clip_action(self, action):
        return np.clip(np.asarray(action, dtype=np.float64), self._low, self._high)

    def _dynamics(self, x: np.ndarray, a: np.ndarray):
        nxt = np.tanh(0.9 * x @ self._a + a @ self._b)
        reward = 1.0 + a @ self._w * 0.1 - 0.05 * np.sum(nxt**2, axis=-1)
        return nxt, reward

    def reset(self, seed: int | None = None) -> np.ndarray:
        self._x = np.random.default_rng(seed).normal(0, 0.1, self.obs_dim)
        self.steps = 0
        return self._x.copy()

    def step(self, action) -> StepResult:
        self._clock.wait(self.step_seconds)
        self._x, reward = self._dynamics(self._x, self.clip_action(action))
        self.steps += 1
        return StepResult(self._x.copy(), float(reward), False, self.steps >= self.max_episode_steps)

    def snapshot(self) -> Snapshot:
        return Snapshot(self.env_id, self._x.copy(), np.zeros(0), self.steps, self._x.copy())

    def restore(self, snap: Snapshot) -> np.ndarray:
        self._x = np.array(snap.physics)
        self.steps = int(snap.steps)
        return self._x.copy()

    def expand(self, parent: Snapshot, actions) -> Children:
        actions = self.clip_action(actions)
        k = len(actions)
        self._clock.wait(k * self.step_seconds)
        nxt, rewards = self._dynamics(np.asarray(parent.physics), actions)
        steps = parent.steps + 1
        return Children(self.env_id, nxt, rewards, np.zeros(k, dtype=bool),
                        np.full(k, steps >= self.max_episode_steps), nxt.copy(),
                        np.zeros((k, 0)), steps)

    def step_states(self, physics, derived, steps: int, actions) -> Children:
        actions = self.clip_action(actions)
        k = len(actions)
        self._clock.wait(k * self.step_seconds)
        nxt, rewards = self._dynamics(np.asarray(physics), actions)
        return Children(self.env_id, nxt, rewards, np.zeros(k, dtype=bool),
                        np.full(k, steps + 1 >= self.max_episode_steps), nxt.copy(),
                        np.zeros((k, 0)), steps + 1)

    def close(self) -> None:
        pass


def calibrate_step_seconds(env_id: str, steps: int = 3000, seed: int = 0) -> float:
    """Median wall-clock of raw physics per env step (``mj_step`` x frame_skip) along random
    trajectories of the real env on this machine."""
    env = SnapshotEnv(env_id)
    m, d, fs = env.model, env.data, env.frame_skip
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    states, actions = [], []
    for i in range(steps):
        states.append(env.snapshot().physics)
        a = rng.uniform(env._low, env._high)
        actions.append(a)
        r = env.step(a)
        if r.terminated or r.truncated:
            env.reset(seed=seed + i + 1)
    times = np.empty(steps)
    for i, (s, a) in enumerate(zip(states, actions)):
        t0 = time.perf_counter()
        mujoco.mj_setState(m, d, s, STATE_SPEC)
        d.ctrl[:] = a
        mujoco.mj_step(m, d, nstep=fs)
        times[i] = time.perf_counter() - t0
    return float(np.median(times))
