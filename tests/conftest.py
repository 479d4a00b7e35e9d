"""Shared fixtures. Ray-based tests share one local instance (``ray_local``), started once."""

from __future__ import annotations

import os

import pytest
import torch

torch.set_num_threads(1)
os.environ.setdefault("RAY_DEDUP_LOGS", "0")
# the session's instance runs its workers at normal priority, as polish-dist's own does
from polish_dist.distributed.cluster import workers_at_our_priority  # noqa: E402

workers_at_our_priority()


@pytest.fixture(scope="session")
def weak_hopper_policy(tmp_path_factory):
    """A briefly trained SB3 PPO policy for Hopper-v5 (weak, but with a meaningful value net)."""
    import gymnasium as gym
    from stable_baselines3 import PPO

    path = tmp_path_factory.mktemp("ppo") / "hopper_weak.zip"
    model = PPO("MlpPolicy", gym.make("Hopper-v5"), seed=0, device="cpu", n_steps=2048)
    model.learn(16384)
    model.save(path)
    return path


@pytest.fixture(scope="session")
def ray_local():
    """One real local Ray instance with 2 CPUs for the whole test session."""
    import ray

    if not ray.is_initialized():
        ray.init(address="local", num_cpus=2, include_dashboard=False, namespace="polish-dist-tests",
                 configure_logging=False)
    yield ray
    ray.shutdown()


TINY = {
    "env": {"id": "Hopper-v5", "max_episode_steps": 40},
    "algo": {"iterations": 1, "segment_length": 8, "rollouts": 2},
    "validation": {"episodes": 2},
    "search": {"num_actions": 4, "simulations": 2},
    "train": {"epochs": 2, "batch_size": 32},
    "eval": {"episodes": 2},
    "run": {"workers": 2},
}


def tiny_config(logdir, **overrides):
    """A Hopper run small enough to take seconds; ``overrides`` use dotted keys."""
    from polish_dist.config import from_dict

    data = {k: dict(v) for k, v in TINY.items()}
    data["run"]["logdir"] = str(logdir)
    cfg = from_dict(data)
    return cfg.replace(**overrides) if overrides else cfg


@pytest.fixture
def tiny(tmp_path):
    return lambda name="run", **kw: tiny_config(tmp_path / name, **kw)


def assert_same_weights(a, b):
    """The latest checkpoints of two run directories hold bit-identical weights."""
    import io
    from pathlib import Path

    import numpy as np

    from polish_dist.checkpoint import latest_checkpoint, read_checkpoint

    def weights(logdir):
        files = read_checkpoint(latest_checkpoint(Path(logdir) / "checkpoints"))
        return torch.load(io.BytesIO(files["learner.pt"]), weights_only=False)["weights"]

    wa, wb = weights(a), weights(b)
    assert wa.keys() == wb.keys()
    for key in wa:
        np.testing.assert_array_equal(wa[key], wb[key], err_msg=key)
