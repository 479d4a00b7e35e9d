"""Exporting a policy for the tools users already have: rl-baselines3-zoo's folder layout.

    DIR/ppo/<env>_<id>/<env>.zip              the SB3 PPO model (what PPO.load opens)
    DIR/ppo/<env>_<id>/<env>/vecnormalize.pkl its frozen observation statistics
    DIR/ppo/<env>_<id>/<env>/config.yml       the hyperparameters rl-zoo3 reads back
    DIR/ppo/<env>_<id>/<env>/args.yml         env id, kwargs and where the policy came from

so ``python -m rl_zoo3.enjoy --algo ppo --env <env> -f DIR --exp-id <id>`` and
``python -m rl_zoo3.record_video ...`` open a POLISH policy as they open a zoo agent.
"""

from __future__ import annotations

import os
from pathlib import Path

import yaml

from polish_dist.errors import PolishError
from polish_dist.algorithm.policy import Policy, vecnormalize_path


def next_exp_id(folder: Path, env_id: str) -> int:
    """rl-zoo3's numbering: one more than the highest ``<env>_<n>`` already there."""
    ids = [int(p.name.rsplit("_", 1)[1]) for p in folder.glob(f"{env_id}_*")
           if p.name.rsplit("_", 1)[1].isdigit()]
    return max(ids, default=0) + 1


def export_zoo(policy: Policy, out: str | os.PathLike, source: str = "",
               env_kwargs: dict | None = None, exp_id: int | None = None) -> Path:
    """Write ``policy`` in rl-zoo3's layout under ``out``; returns the experiment folder."""
    env_id = policy.env_id
    if not env_id:
        raise PolishError("the policy doesn't say which env it was trained on; can't name the "
                          "rl-zoo3 folder")
    algo_dir = Path(out) / "ppo"
    algo_dir.mkdir(parents=True, exist_ok=True)
    exp_id = exp_id if exp_id is not None else next_exp_id(algo_dir, env_id)
    exp_dir = algo_dir / f"{env_id}_{exp_id}"
    if exp_dir.exists():
        raise PolishError(f"{exp_dir} already exists; pick another --exp-id or folder")
    stats = exp_dir / env_id
    stats.mkdir(parents=True)
    model = policy.save_sb3(exp_dir / f"{env_id}.zip")
    normalize = policy.obs_norm is not None
    if normalize:
        # rl-zoo3 reads the statistics as <stats>/vecnormalize.pkl
        os.replace(vecnormalize_path(model), stats / "vecnormalize.pkl")
    config = {"policy": "MlpPolicy", "n_envs": 1,
              "normalize": str({"norm_obs": normalize, "norm_reward": False}) if normalize
              else False}
    if env_kwargs:
        config["env_kwargs"] = dict(env_kwargs)
    (stats / "config.yml").write_text(yaml.safe_dump(config, sort_keys=True))
    (stats / "args.yml").write_text(yaml.safe_dump(
        {"algo": "ppo", "env": env_id, "env_kwargs": dict(env_kwargs) if env_kwargs else None,
         "exported_from": source, "trained_with": "polish-dist"}, sort_keys=True))
    return exp_dir
