"""The search's model of the world: a gymnasium MuJoCo env with exact snapshot/restore."""

from __future__ import annotations


def make_env(env_config):
    """The env an ``EnvConfig`` describes: a ``SnapshotEnv``, or for the emulated-cluster
    benchmark (``env.emulate_step_s``) an ``EmulatedEnv`` whose physics is a calibrated
    wait."""
    if env_config.emulate_step_s is not None:
        from polish_dist.algorithm.envs.emulated import EmulatedEnv

        return EmulatedEnv(env_config.id, env_config.kwargs, env_config.max_episode_steps,
                           step_seconds=env_config.emulate_step_s)
    from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv

    return SnapshotEnv(env_config.id, env_config.kwargs, env_config.max_episode_steps)
