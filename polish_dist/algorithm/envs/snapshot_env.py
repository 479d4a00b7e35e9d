"""A gymnasium MuJoCo environment with exact snapshot/restore: the generative model MCTS needs.

A snapshot is everything ``mj_step`` reads (``mj_getState`` with ``mjSTATE_INTEGRATION``: the
full physics state plus the solver's warm start, which ``mjSTATE_FULLPHYSICS`` leaves out and
without which a replay differs in the last bits; plus applied forces, mocap and user data), the body positions some envs read *before* they simulate (Ant's
forward reward uses the torso's ``xpos``, which ``mj_setState`` does not restore), the absolute
step count for the time limit, and the observation at that state (Ant's contact forces are only
refreshed by a step, so an observation can't always be recomputed after a restore).

We step ``env.unwrapped`` and keep the time limit ourselves: gymnasium's ``TimeLimit`` counts
steps in wrapper state that a snapshot would otherwise have to carry.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

from polish_dist.algorithm import native
from polish_dist.algorithm.envs.fast_step import fast_model_for
from polish_dist.errors import EnvError, NumericalError

STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


@dataclass(frozen=True)
class Snapshot:
    """Everything needed to put a fresh env of the same id in exactly this state."""

    env_id: str
    physics: np.ndarray  # mj_getState(mjSTATE_INTEGRATION)
    derived: np.ndarray  # xpos and xipos, flattened: read by some envs before they step
    steps: int  # steps taken since reset, for the time limit
    obs: np.ndarray  # the observation at this state


@dataclass
class Children:
    """The K states reached by stepping K actions from one parent state (one tree expansion)."""

    env_id: str
    obs: np.ndarray  # (K, obs_dim)
    rewards: np.ndarray  # (K,)
    terminated: np.ndarray  # (K,) bool
    truncated: np.ndarray  # (K,) bool
    physics: np.ndarray  # (K, n_physics)
    derived: np.ndarray  # (K, n_derived)
    steps: int  # the children's common step count

    def __len__(self) -> int:
        return len(self.rewards)

    def snapshot(self, k: int) -> Snapshot:
        return Snapshot(self.env_id, self.physics[k], self.derived[k], self.steps, self.obs[k])


@dataclass
class StepResult:
    obs: np.ndarray
    reward: float
    terminated: bool
    truncated: bool


def make_gym_env(env_id: str, env_kwargs: dict | None = None) -> gym.Env:
    """``gym.make`` with a one-line error for ids that don't exist."""
    try:
        return gym.make(env_id, **(env_kwargs or {}))
    except gym.error.Error as exc:  # NameNotFound, VersionNotFound, NamespaceNotFound, ...
        raise EnvError(f"unknown environment id {env_id!r}: {exc}") from None
    except TypeError as exc:
        raise EnvError(f"bad env kwargs for {env_id!r}: {exc}") from None


class SnapshotEnv:
    """One env instance: reset, step, snapshot, restore, and batched expansion of K children."""

    def __init__(
        self,
        env_id: str,
        env_kwargs: dict | None = None,
        max_episode_steps: int | None = None,
        fast_path: bool = True,
    ):
        self.env_id = env_id
        self.env_kwargs = dict(env_kwargs or {})
        self._gym = make_gym_env(env_id, self.env_kwargs)
        self.unwrapped = self._gym.unwrapped
        if not isinstance(self.unwrapped, MujocoEnv):
            raise EnvError(
                f"environment {env_id!r} is not a MuJoCo env: POLISH's search needs an exact "
                "snapshot/restore of the simulator state, which polish-dist provides for MuJoCo"
            )
        self.model = self.unwrapped.model
        self.data = self.unwrapped.data
        spec_limit = self._gym.spec.max_episode_steps if self._gym.spec else None
        self.max_episode_steps = int(max_episode_steps or spec_limit or 1000)
        self.observation_space = self.unwrapped.observation_space
        self.action_space = self.unwrapped.action_space
        self._low = self.action_space.low.astype(np.float64)
        self._high = self.action_space.high.astype(np.float64)
        self.frame_skip = self.unwrapped.frame_skip
        self.n_physics = mujoco.mj_stateSize(self.model, STATE_SPEC)
        self.n_derived = 6 * self.model.nbody
        self.fast_model = fast_model_for(env_id, self.unwrapped) if fast_path else None
        # The fast path's loop over the K children runs in C when the kernel is built.
        self._stepper = None
        if self.fast_model is not None and native.enabled():
            self._stepper = native.make_stepper(self.model, self.data, self.frame_skip,
                                                STATE_SPEC,
                                                self.fast_model.needs_contact_forces)
        self.steps = 0
        self._obs: np.ndarray | None = None
        self._check_round_trip()
        self._obs = None

    # ------------------------------------------------------------------ basic env interface
    @property
    def obs_dim(self) -> int:
        return int(np.prod(self.observation_space.shape))

    @property
    def act_dim(self) -> int:
        return int(np.prod(self.action_space.shape))

    def clip_action(self, action: np.ndarray) -> np.ndarray:
        # SB3 clips Gaussian samples to the action bounds before the env sees them; so do we.
        return np.clip(np.asarray(action, dtype=np.float64), self._low, self._high)

    def reset(self, seed: int | None = None) -> np.ndarray:
        obs, _ = self.unwrapped.reset(seed=seed)
        self.steps = 0
        self._obs = np.asarray(obs, dtype=np.float64)
        return self._obs

    def step(self, action: np.ndarray) -> StepResult:
        if self._obs is None:
            raise RuntimeError("step() before reset() or restore()")
        obs, reward, terminated, _, _ = self.unwrapped.step(self.clip_action(action))
        self.steps += 1
        self._obs = np.asarray(obs, dtype=np.float64)
        self._check_finite(self._obs[None], np.array([reward]), np.array([terminated]))
        truncated = (not terminated) and self.steps >= self.max_episode_steps
        return StepResult(self._obs, float(reward), bool(terminated), bool(truncated))

    def _check_finite(self, obs: np.ndarray, rewards: np.ndarray, terminated: np.ndarray,
                      steps: int | None = None) -> None:
        """NaN or inf from the simulator stops the run here, before it reaches a tree or a
        dataset. (A non-finite observation at a terminal state is never used, so it passes.)"""
        if np.isfinite(obs.sum() + rewards.sum()):  # all finite (the common case, one pass)
            return
        where = f"{self.env_id} at step {self.steps if steps is None else steps}"
        if not np.isfinite(rewards).all():
            raise NumericalError(f"non-finite reward from {where}")
        if not (np.isfinite(obs).all(axis=1) | terminated).all():
            raise NumericalError(f"non-finite observation from {where}")

    # ------------------------------------------------------------------ snapshots
    def snapshot(self) -> Snapshot:
        if self._obs is None:
            raise RuntimeError("snapshot() before reset() or restore()")
        physics = np.empty(self.n_physics)
        mujoco.mj_getState(self.model, self.data, physics, STATE_SPEC)
        return Snapshot(self.env_id, physics, self._derived(), self.steps, self._obs.copy())

    def restore(self, snap: Snapshot) -> np.ndarray:
        if snap.env_id != self.env_id:
            raise EnvError(f"snapshot of {snap.env_id!r} can't be restored into {self.env_id!r}")
        self._set_physics(snap.physics, snap.derived)
        self.steps = int(snap.steps)
        self._obs = np.array(snap.obs, dtype=np.float64)
        return self._obs

    def perturbed(self, snap: Snapshot, scale: float, rng: np.random.Generator) -> Snapshot:
        """``snap`` with N(0, scale^2) added to every qpos and qvel (the same time step): a
        state a student can't tell from ``snap``, to ask whether what is found there holds in
        its neighbourhood. The env is left in the new state."""
        self.restore(snap)
        u = self.unwrapped
        qpos = u.data.qpos + scale * rng.standard_normal(u.model.nq)
        qvel = u.data.qvel + scale * rng.standard_normal(u.model.nv)
        u.set_state(qpos, qvel)  # mj_forward: positions, contacts and sensors follow
        self._obs = np.asarray(u._get_obs(), dtype=np.float64)
        return self.snapshot()

    def state_from_obs(self, obs: np.ndarray) -> Snapshot:
        """The state an observation shows, for envs whose observation is qpos without its
        first k (horizontal) coordinates, then qvel, then anything else (Ant's contact forces):
        k = 0, 1 or 2, the one whose rebuilt state shows the same qpos and qvel. The dropped
        coordinates are set to 0 (these envs' dynamics and rewards don't depend on them), the
        step count to 0, and the solver starts cold; the snapshot keeps ``obs`` itself as its
        observation (Ant's contact forces are a step's, which no restore recomputes). The body
        positions are the state's own, where a stepped env's lag one step, so Ant's first
        forward reward from it differs in the fourth decimal. So a labelled state that kept
        only its observation can be searched again. The env is left in the new state."""
        obs = np.asarray(obs, dtype=np.float64)
        u = self.unwrapped
        nq, nv = u.model.nq, u.model.nv
        for k in (0, 1, 2):
            n = nq - k + nv
            if n > obs.size:
                continue
            mujoco.mj_resetData(self.model, self.data)
            u.set_state(np.concatenate([np.zeros(k), obs[:nq - k]]), obs[nq - k:n])
            shown = np.asarray(u._get_obs(), dtype=np.float64)
            if shown.shape == obs.shape and np.allclose(shown[:n], obs[:n], rtol=1e-9,
                                                        atol=1e-9):
                self.steps = 0
                self._obs = obs.copy()
                return self.snapshot()
        raise EnvError(f"{self.env_id}'s observation does not hold its state (qpos without up "
                       "to 2 leading coordinates, then qvel): a state can't be rebuilt from it")

    def _derived(self) -> np.ndarray:
        return np.concatenate([self.data.xpos.ravel(), self.data.xipos.ravel()])

    def _set_physics(self, physics: np.ndarray, derived: np.ndarray) -> None:
        mujoco.mj_setState(self.model, self.data, physics, STATE_SPEC)
        nb3 = 3 * self.model.nbody
        self.data.xpos[:] = derived[:nb3].reshape(-1, 3)
        self.data.xipos[:] = derived[nb3:].reshape(-1, 3)

    # ------------------------------------------------------------------ batched expansion
    def expand(self, parent: Snapshot, actions: np.ndarray) -> Children:
        """Step each of the K ``actions`` from ``parent``; the env is left in an unspecified state."""
        actions = self.clip_action(actions)
        if self.fast_model is not None:
            return self._expand_fast(parent, actions)
        return self._expand_generic(parent, actions)

    def step_states(self, physics: np.ndarray, derived: np.ndarray, steps: int,
                    actions: np.ndarray) -> Children:
        """Step K states, row i (its ``physics`` and ``derived`` as in a ``Snapshot``, all at
        step count ``steps``) with action i: K rollouts advanced one step in lockstep. The env
        is left in an unspecified state."""
        actions = self.clip_action(actions)
        physics = np.ascontiguousarray(physics, dtype=np.float64)
        derived = np.ascontiguousarray(derived, dtype=np.float64)
        k = len(actions)
        if self.fast_model is None:
            return self._step_generic(physics, derived, steps, actions)
        m, fm = self.model, self.fast_model
        before = fm.positions_before(physics, derived)
        out_physics = np.empty((k, self.n_physics))
        out_derived = np.empty((k, self.n_derived))
        cfrc = np.empty((k, m.nbody, 6)) if fm.needs_contact_forces else None
        if self._stepper is not None:
            native.kernel().step_children(self._stepper, physics, actions, out_physics,
                                          out_derived, cfrc, False)
        else:
            self._step_children(physics, actions, out_physics, out_derived, cfrc)
        return self._children_of(before, out_physics, out_derived, cfrc, actions, steps + 1)

    def _children_of(self, before, physics, derived, cfrc, actions, steps) -> Children:
        """What ``env.step`` returns for each stepped state, computed for the batch."""
        m = self.model
        qpos = physics[:, 1 : 1 + m.nq]  # the state vector: time, qpos, qvel (mjtState order)
        qvel = physics[:, 1 + m.nq : 1 + m.nq + m.nv]
        obs, rewards, terminated = self.fast_model.evaluate(
            before, qpos, qvel, derived[:, : 3 * m.nbody], cfrc, actions)
        self._check_finite(obs, rewards, terminated, steps)
        truncated = (~terminated) & (steps >= self.max_episode_steps)
        return Children(self.env_id, obs, rewards, terminated, truncated, physics, derived, steps)

    def _step_generic(self, physics, derived, steps, actions) -> Children:
        k = len(actions)
        out = Children(self.env_id, obs=np.empty((k, self.obs_dim)), rewards=np.empty(k),
                       terminated=np.zeros(k, dtype=bool), truncated=np.zeros(k, dtype=bool),
                       physics=np.empty((k, self.n_physics)),
                       derived=np.empty((k, self.n_derived)), steps=steps + 1)
        for i in range(k):
            self._set_physics(physics[i], derived[i])
            obs, reward, terminated, _, _ = self.unwrapped.step(actions[i])
            out.obs[i], out.rewards[i], out.terminated[i] = obs, reward, terminated
            mujoco.mj_getState(self.model, self.data, out.physics[i], STATE_SPEC)
            out.derived[i] = self._derived()
        out.truncated[:] = (~out.terminated) & (out.steps >= self.max_episode_steps)
        self._check_finite(out.obs, out.rewards, out.terminated, out.steps)
        return out

    def _expand_generic(self, parent: Snapshot, actions: np.ndarray) -> Children:
        k = len(actions)
        return self._step_generic(np.broadcast_to(parent.physics, (k, self.n_physics)),
                                  np.broadcast_to(parent.derived, (k, self.n_derived)),
                                  parent.steps, actions)

    def _expand_fast(self, parent: Snapshot, actions: np.ndarray) -> Children:
        # One lean loop of MuJoCo calls per child (no gymnasium Python per step), then observations,
        # rewards and terminations for the whole batch in numpy; tests prove it equal to env.step.
        m, d, fm = self.model, self.data, self.fast_model
        k = len(actions)
        self._set_physics(parent.physics, parent.derived)
        before = fm.position_before(d)
        physics = np.empty((k, self.n_physics))
        derived = np.empty((k, self.n_derived))
        cfrc = np.empty((k, m.nbody, 6)) if fm.needs_contact_forces else None
        if self._stepper is not None:
            native.kernel().step_children(self._stepper, parent.physics, actions, physics,
                                          derived, cfrc, False)
        else:
            self._step_children(parent.physics, actions, physics, derived, cfrc)
        return self._children_of(before, physics, derived, cfrc, actions, parent.steps + 1)

    def _step_children(self, parent_physics, actions, physics=None, derived=None,
                       cfrc=None) -> None:
        """The K children's physics, one lean loop of MuJoCo calls (``_native.c`` does the same
        loop in C); with no ``physics`` to fill, the physics alone. ``parent_physics``: one state
        for all K, or one per action (rows)."""
        m, d = self.model, self.data
        xpos, xipos, ctrl = d.xpos, d.xipos, d.ctrl  # views into mjData, fetched once
        nb3 = 3 * m.nbody
        fs = self.frame_skip
        per_row = parent_physics.ndim == 2
        for i in range(len(actions)):
            mujoco.mj_setState(m, d, parent_physics[i] if per_row else parent_physics, STATE_SPEC)
            ctrl[:] = actions[i]
            mujoco.mj_step(m, d, nstep=fs)
            if physics is None:
                continue
            if cfrc is not None:
                mujoco.mj_rnePostConstraint(m, d)
                cfrc[i] = d.cfrc_ext
            mujoco.mj_getState(m, d, physics[i], STATE_SPEC)
            derived[i, :nb3] = xpos.ravel()
            derived[i, nb3:] = xipos.ravel()

    @property
    def native(self) -> bool:
        """Whether expansions step their children in the C kernel."""
        return self._stepper is not None

    def step_physics_only(self, parent_physics: np.ndarray, actions: np.ndarray) -> None:
        """Each action's physics from the parent (or, given K parents, from its own) and nothing
        else (no states kept, no observations): the ceiling ``polish-dist bench search`` holds
        expansions and rollouts against. In C when expansions are; else raw MuJoCo calls."""
        parent_physics = np.ascontiguousarray(parent_physics, dtype=np.float64)
        if self._stepper is not None:
            native.kernel().step_children(self._stepper, parent_physics, actions, None, None,
                                          None, True)
        else:
            self._step_children(parent_physics, actions)

    # ------------------------------------------------------------------ start-up check
    def _check_round_trip(self) -> None:
        """Fail at start, naming the env, if restore + replay is not bit-identical."""
        rng = np.random.default_rng(0)
        actions = rng.uniform(self._low, self._high, size=(3,) + self.action_space.shape)
        self.reset(seed=0)
        snap = self.snapshot()
        first = [self.step(a) for a in actions]
        self.restore(snap)
        second = [self.step(a) for a in actions]
        for a, b in zip(first, second):
            if not (np.array_equal(a.obs, b.obs) and a.reward == b.reward):
                raise EnvError(
                    f"environment {self.env_id!r} can't be snapshotted: replaying the same "
                    "actions after a restore gave different observations or rewards"
                )

    def render(self):
        """The current state as the env's ``render_mode`` draws it (made with that kwarg)."""
        return self.unwrapped.render()

    def close(self) -> None:
        self._gym.close()
