"""The Python API: everything the CLI does, callable from a script or a notebook.

    import polish_dist as pd
    cfg = pd.load_config("configs/hopper.yaml", ["algo.iterations=5", "run.workers=4"])
    result = pd.train(cfg)                       # a local Ray instance, or cfg.run.address
    mean, std, _ = pd.evaluate(result.checkpoint, episodes=10)
    policy = pd.load_policy(result.checkpoint)   # an SB3-compatible policy
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from polish_dist.checkpoint import (MANIFEST, describe_skipped, list_checkpoints,
                                    newest_intact_checkpoint, read_checkpoint)
from polish_dist.config import Config
from polish_dist.errors import CheckpointError, PolishError
from polish_dist.metrics import Display
from polish_dist.algorithm.policy import Policy


def train(config: Config | str | os.PathLike | None = None, overrides=(), *,
          resume: bool = False, overwrite: bool = False, display: bool | Display = True,
          callbacks=(), ray_output: bool = False):
    """Run POLISH as configured; returns a ``RunResult`` (history, last checkpoint, log dir).

    ``config``: a ``Config``, a YAML file, or None (the defaults; with ``resume``, the run's own
    config, found in ``run.logdir``), or a ``run_dir.RunPlan`` already made. ``overrides``: ``"section.key=value"`` strings or
    ``("section.key", value)`` pairs. Starts a local Ray instance (and shuts it down after)
    unless Ray is already initialised or ``run.address`` / $RAY_ADDRESS names a cluster.
    Ray's own messages go to ``<logdir>/ray.log`` unless ``ray_output``."""
    from polish_dist.distributed.driver import Driver
    from polish_dist.run_dir import RunPlan, plan_run

    plan = config if isinstance(config, RunPlan) else plan_run(
        config, overrides, resume=resume, overwrite=overwrite)
    if not isinstance(display, Display):
        display = Display(enabled=bool(display))
    return Driver(plan, display=display, callbacks=callbacks, ray_output=ray_output).run()


def find_checkpoint(path: str | os.PathLike) -> tuple[Path, list]:
    """A run directory, a checkpoints directory or one checkpoint -> the checkpoint directory
    (for a directory of checkpoints, the newest intact one) and the damaged newer ones passed
    over, each with why."""
    path = Path(path)
    if (path / MANIFEST).is_file():
        return path, []
    for root in (path / "checkpoints", path):
        if list_checkpoints(root):
            found, skipped = newest_intact_checkpoint(root)
            if found is not None:
                return found, skipped
            if skipped:
                raise CheckpointError(f"no intact checkpoint at {path} "
                                      f"({describe_skipped(skipped)})")
    raise CheckpointError(f"no checkpoint found at {path}")


def resolve_checkpoint(path: str | os.PathLike) -> Path:
    """``find_checkpoint``'s checkpoint; a warning names any damaged one it passed over."""
    found, skipped = find_checkpoint(path)
    if skipped:
        import warnings

        warnings.warn(f"{describe_skipped(skipped)}; using {found}", stacklevel=2)
    return found


def load_policy(path: str | os.PathLike, candidate: bool = False) -> Policy:
    """A policy from an SB3 ``.zip``, a checkpoint directory or a run directory.

    ``candidate``: the checkpoint's last fit instead of its policy in use (the residual
    learner keeps a fit that validation undid as ``candidate.pt``: what
    ``algo.rollout_policy: candidate`` rolls out), in the same network."""
    from polish_dist.algorithm.learning.residual_learner import CANDIDATE_FILE, read_candidate

    path = Path(path)
    if path.suffix == ".zip" or path.is_file():
        if candidate:
            raise PolishError(f"{path} is a policy file, which holds no candidate; give a "
                              f"checkpoint or run directory")
        return Policy.load_sb3(path)
    ckpt = resolve_checkpoint(path)
    files = read_checkpoint(ckpt)  # verify checksums before trusting the files
    policy = Policy.load_sb3(ckpt / "policy.zip")
    if candidate:
        fit = read_candidate(files)
        if fit is None:
            raise PolishError(f"checkpoint {ckpt} holds no {CANDIDATE_FILE} (only a residual "
                              f"learner's checkpoints after their first fit do)")
        policy.set_weights(fit[0])
    return policy


def describe_policy_source(path: str | os.PathLike) -> str:
    """Which file a policy path resolves to: the .zip itself, or the checkpoint directory."""
    path = Path(path)
    if path.suffix == ".zip" or path.is_file():
        return f"policy {path}"
    found, skipped = find_checkpoint(path)
    return f"checkpoint {found}" + (f" ({describe_skipped(skipped)})" if skipped else "")


def checkpoint_config(path: str | os.PathLike) -> dict | None:
    """The config (as a dict) of the run a checkpoint or run directory belongs to; None for a
    bare policy .zip or a checkpoint that doesn't hold one."""
    import json

    path = Path(path)
    if path.suffix == ".zip" or path.is_file():
        return None
    try:
        files = read_checkpoint(resolve_checkpoint(path))
        return json.loads(files["state.json"])["config"]
    except (CheckpointError, KeyError, ValueError):
        return None


def evaluation_horizon(path: str | os.PathLike, max_episode_steps: int | None = None,
                       env_id: str | None = None) -> int:
    """The T an evaluation of ``path`` uses: the one given, else the run's own (a checkpoint),
    else the env's registered limit."""
    if max_episode_steps is not None:
        if max_episode_steps < 1:
            raise PolishError(f"--max-episode-steps = {max_episode_steps}: must be >= 1")
        return int(max_episode_steps)
    config = checkpoint_config(Path(path))
    if config is not None and (env_id is None or env_id == config["env"]["id"]):
        return int(config["env"]["max_episode_steps"])
    import gymnasium as gym

    policy_env = env_id or load_policy(path).env_id
    try:
        spec = gym.spec(policy_env) if policy_env else None
    except gym.error.Error:
        spec = None
    return int(spec.max_episode_steps) if spec and spec.max_episode_steps else 1000


def evaluate(path: str | os.PathLike, episodes: int = 10, env_id: str | None = None,
             seed: int = 0, deterministic: bool = True, max_episode_steps: int | None = None,
             candidate: bool = False):
    """(mean, std, returns) of a policy's episode returns; its mean action by default.

    The horizon is ``max_episode_steps``, else the run's own T (for a run or checkpoint), else
    the env's limit (``evaluation_horizon``). ``candidate``: the checkpoint's last fit
    (``load_policy``)."""
    returns = [r for r, _ in evaluate_episodes(path, episodes, env_id, seed, deterministic,
                                               max_episode_steps, candidate)]
    return float(np.mean(returns)), float(np.std(returns)), returns


def evaluate_episodes(path: str | os.PathLike, episodes: int = 10, env_id: str | None = None,
                      seed: int = 0, deterministic: bool = True,
                      max_episode_steps: int | None = None,
                      candidate: bool = False) -> list[tuple[float, int]]:
    """``evaluate``'s episodes as (return, length): an episode shorter than the horizon ended
    on the env's termination (a fall, on Hopper and Walker2d)."""
    from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
    from polish_dist.algorithm.rollout import episodes as run_episodes

    if episodes < 1:
        raise PolishError(f"--episodes = {episodes}: must be >= 1")
    policy = load_policy(path, candidate)
    env_id = env_id or policy.env_id
    if env_id is None:
        raise PolishError(f"{path} doesn't say which env it was trained on; pass --env")
    env = SnapshotEnv(env_id, max_episode_steps=evaluation_horizon(path, max_episode_steps,
                                                                   env_id))
    policy.check_fits(env.obs_dim, env.act_dim, env_id)
    return run_episodes(env, policy.numpy(), episodes, seed, deterministic)
