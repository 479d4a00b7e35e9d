"""The policy: stable-baselines3's own ``ActorCriticPolicy``, with frozen normalisation statistics.

Using SB3's class (separate 2x64 tanh MLPs for the Gaussian actor and the value function, a
state-independent log-std) means a PPO ``.zip`` pretrained with SB3 loads as the initial policy,
and every policy we train saves back as a ``.zip`` that ``PPO.load`` and ``evaluate_policy`` open.

Observations are normalised with VecNormalize statistics, frozen for the whole run (the search
and the learner must see the same input mapping). Where the PPO pretraining also normalised
rewards, the value network predicts returns in those scaled units, so the search and the value
targets use ``reward * reward_scale`` too; returns are always reported in raw env units.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy

from polish_dist.errors import PolicyError, first_line
from polish_dist.algorithm.numpy_policy import NumpyPolicy
from polish_dist.algorithm.weights import ObsNormalizer, PolicyWeights

ACTIVATIONS = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}
METADATA_KEY = "polish_metadata"  # where our env id and normaliser live in an SB3 .zip


class Policy:
    """An SB3 actor-critic plus what POLISH needs beside it (env id, normaliser, reward scale)."""

    def __init__(self, sb3_policy: ActorCriticPolicy, env_id: str | None,
                 obs_norm: ObsNormalizer | None = None, reward_scale: float = 1.0):
        if not isinstance(sb3_policy.action_dist, DiagGaussianDistribution):
            raise PolicyError(
                f"policy's action distribution is {type(sb3_policy.action_dist).__name__}; "
                "POLISH needs a diagonal Gaussian (a PPO MlpPolicy on a Box action space, no gSDE)")
        self.torch = sb3_policy
        self.env_id = env_id
        self.obs_norm = obs_norm
        self.reward_scale = float(reward_scale)

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(cls, observation_space: spaces.Box, action_space: spaces.Box, env_id: str | None,
               net_arch=(64, 64), activation: str = "tanh", log_std_init: float = 0.0,
               seed: int = 0, obs_norm: ObsNormalizer | None = None,
               reward_scale: float = 1.0) -> "Policy":
        torch.manual_seed(seed)
        kwargs = policy_kwargs(net_arch, activation, log_std_init)
        sb3 = ActorCriticPolicy(observation_space, action_space, lambda _: 3e-4, **kwargs)
        return cls(sb3, env_id, obs_norm, reward_scale)

    @property
    def observation_space(self) -> spaces.Box:
        return self.torch.observation_space

    @property
    def action_space(self) -> spaces.Box:
        return self.torch.action_space

    def check_fits(self, obs_dim: int, act_dim: int, env_id: str) -> None:
        got_obs = int(np.prod(self.observation_space.shape))
        got_act = int(np.prod(self.action_space.shape))
        if (got_obs, got_act) != (obs_dim, act_dim):
            raise PolicyError(
                f"policy (made for {self.env_id or 'an unknown env'}) has observation/action "
                f"shape ({got_obs}, {got_act}) but {env_id} has ({obs_dim}, {act_dim})")

    # ------------------------------------------------------------------ weights
    def get_weights(self) -> dict[str, np.ndarray]:
        """The parameters as numpy arrays: what the learner publishes through the object store."""
        return {k: v.detach().cpu().numpy().copy() for k, v in self.torch.state_dict().items()}

    def set_weights(self, weights: dict[str, np.ndarray]) -> None:
        self.torch.load_state_dict({k: torch.as_tensor(np.array(v)) for k, v in weights.items()})

    @property
    def activation(self) -> str:
        for name, cls in ACTIVATIONS.items():
            if self.torch.activation_fn is cls:
                return name
        raise PolicyError(f"unsupported activation {self.torch.activation_fn.__name__}; "
                          f"POLISH's inference path supports {sorted(ACTIVATIONS)}")

    def numpy(self) -> NumpyPolicy:
        return NumpyPolicy.from_state_dict(self.torch.state_dict(), self.activation,
                                           self.obs_norm, self.reward_scale)

    def to_weights(self, version: int) -> PolicyWeights:
        """What the learner publishes: numpy parameters plus what inference needs."""
        return PolicyWeights(self.get_weights(), self.activation, self.obs_norm,
                             self.reward_scale, version)

    def metadata(self) -> dict:
        return {"env_id": self.env_id, "reward_scale": self.reward_scale,
                "obs_norm": self.obs_norm.to_dict() if self.obs_norm else None}

    # ------------------------------------------------------------------ SB3 files
    def save_sb3(self, path: str | os.PathLike, optimizer: torch.optim.Optimizer | None = None,
                 ) -> Path:
        """Write an SB3 PPO ``.zip`` (plus ``*_vecnormalize.pkl`` when there's a normaliser)."""
        path = Path(path)
        model = PPO("MlpPolicy", env=None, _init_setup_model=False, device="cpu",
                    policy_kwargs=self._policy_kwargs())
        model.observation_space = self.observation_space
        model.action_space = self.action_space
        model.n_envs = 1
        model.n_steps = 8  # only sizes the (unused) rollout buffer of this shell
        model._setup_model()
        model.policy.load_state_dict(self.torch.state_dict())
        if optimizer is not None:
            model.policy.optimizer.load_state_dict(optimizer.state_dict())
        setattr(model, METADATA_KEY, self.metadata())
        model.save(path)
        if self.obs_norm is not None:
            write_vecnormalize(vecnormalize_path(path), self)
        return path

    @classmethod
    def from_bytes(cls, policy_zip: bytes, vecnormalize: bytes | None = None) -> "Policy":
        """A policy from a checkpoint's files (its .zip and, if any, VecNormalize pickle)."""
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "policy.zip"
            path.write_bytes(policy_zip)
            if vecnormalize is not None:
                vecnormalize_path(path).write_bytes(vecnormalize)
            return cls.load_sb3(path)

    @classmethod
    def load_sb3(cls, path: str | os.PathLike, vecnormalize: str | os.PathLike | None = None,
                 env_id: str | None = None) -> "Policy":
        """Load any SB3 PPO ``.zip``; normalisation from its metadata or a VecNormalize pickle."""
        path = Path(path)
        if not path.is_file():
            raise PolicyError(f"policy file not found: {path}")
        if not zipfile.is_zipfile(path):
            raise PolicyError(f"{path} is not an SB3 model .zip (not a zip file)")
        try:
            with zipfile.ZipFile(path) as zf:
                names = set(zf.namelist())
        except zipfile.BadZipFile as exc:
            raise PolicyError(f"{path} is a corrupt zip: {exc}") from None
        if "data" not in names or "policy.pth" not in names:
            raise PolicyError(f"{path} is not an SB3 model .zip (no data/policy.pth inside)")
        try:
            model = PPO.load(path, device="cpu")
        except Exception as exc:  # SB3 raises many kinds; the user needs the one line
            raise PolicyError(f"{path} is not a loadable SB3 PPO model: "
                              f"{type(exc).__name__}: {first_line(exc)}") from None
        if not isinstance(model.policy, ActorCriticPolicy):
            raise PolicyError(f"{path} holds a {type(model.policy).__name__}, not a PPO "
                              "ActorCriticPolicy")
        if not isinstance(model.action_space, spaces.Box):
            raise PolicyError(f"{path} has a {type(model.action_space).__name__} action space; "
                              "POLISH needs continuous (Box) actions")
        meta = getattr(model, METADATA_KEY, None) or {}
        obs_norm = ObsNormalizer.from_dict(meta["obs_norm"]) if meta.get("obs_norm") else None
        reward_scale = float(meta.get("reward_scale", 1.0))
        vn = Path(vecnormalize) if vecnormalize else None
        if vn is None and obs_norm is None and vecnormalize_path(path).is_file():
            vn = vecnormalize_path(path)
        if vn is not None:
            obs_norm, reward_scale = read_vecnormalize(vn)
        return cls(model.policy, meta.get("env_id") or env_id, obs_norm, reward_scale)

    def _policy_kwargs(self) -> dict:
        p = self.torch
        return {"net_arch": p.net_arch, "activation_fn": p.activation_fn,
                "log_std_init": p.log_std_init, "ortho_init": p.ortho_init,
                "share_features_extractor": p.share_features_extractor}


def same_weights(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    """Whether two ``get_weights`` results are the same network, to the last bit."""
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def policy_kwargs(net_arch, activation: str, log_std_init: float) -> dict:
    if activation not in ACTIVATIONS:
        raise PolicyError(f"unknown activation {activation!r} (choose from {sorted(ACTIVATIONS)})")
    arch = [int(n) for n in net_arch]
    return {"net_arch": {"pi": arch, "vf": list(arch)}, "activation_fn": ACTIVATIONS[activation],
            "log_std_init": float(log_std_init)}


def vecnormalize_path(zip_path: Path) -> Path:
    zip_path = Path(zip_path)
    return zip_path.with_name(zip_path.stem + "_vecnormalize.pkl")


def read_vecnormalize(path: str | os.PathLike) -> tuple[ObsNormalizer | None, float]:
    """Normaliser and reward scale from a pickle written by ``VecNormalize.save``."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            vn = pickle.load(f)
        obs_rms = vn.obs_rms
        eps = float(vn.epsilon)
    except Exception as exc:
        raise PolicyError(f"{path} is not a VecNormalize statistics file: "
                          f"{type(exc).__name__}: {exc}") from None
    obs_norm = None
    if getattr(vn, "norm_obs", True):
        obs_norm = ObsNormalizer(np.asarray(obs_rms.mean, dtype=np.float64),
                                 np.asarray(obs_rms.var, dtype=np.float64),
                                 float(vn.clip_obs), eps)
    scale = 1.0
    if getattr(vn, "norm_reward", False):
        scale = float(1.0 / np.sqrt(vn.ret_rms.var + eps))
    return obs_norm, scale


def write_vecnormalize(path: Path, policy: Policy) -> None:
    """A pickle ``VecNormalize.load`` opens, holding the policy's frozen statistics."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    class SpacesOnly(gym.Env):  # VecNormalize wants a VecEnv; only its spaces matter here
        observation_space, action_space = policy.observation_space, policy.action_space

    norm = policy.obs_norm
    vn = VecNormalize(DummyVecEnv([SpacesOnly]), training=False, norm_obs=True,
                      norm_reward=policy.reward_scale != 1.0, clip_obs=norm.clip,
                      epsilon=norm.epsilon)
    vn.obs_rms.mean, vn.obs_rms.var = norm.mean.copy(), norm.var.copy()
    # VecNormalize divides rewards by sqrt(ret_var + eps): store the scale in that form.
    vn.ret_rms.var = np.float64(1.0 / policy.reward_scale**2 - norm.epsilon)
    vn.save(path)
