"""The learner: aggregates the iteration's search data (and earlier iterations' when
aggregation is on), trains, and produces the weights to publish. Plain Python; the Ray actor in
``distributed/actors.py`` wraps it."""

from __future__ import annotations

import copy
import dataclasses
import io
import tempfile
from pathlib import Path

import numpy as np
import torch

from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.errors import CheckpointError
from polish_dist.algorithm.learning.dataset import Dataset, RolloutData
from polish_dist.algorithm.learning.settings import TrainConfig
from polish_dist.algorithm.learning.train_stats import TrainStats
from polish_dist.algorithm.learning.update import PolicyUpdate
from polish_dist.algorithm.policy import Policy, PolicyWeights, same_weights, vecnormalize_path
from polish_dist.seeds import derive_seed

POLICY_FILE = "policy.zip"
VECNORMALIZE_FILE = "policy_vecnormalize.pkl"


def run_policy(policy_config, env: SnapshotEnv, seed: int,
               files: dict[str, bytes] | None = None) -> Policy:
    """The policy a run holds: a checkpoint's (``files``, its VecNormalize statistics
    included) when resuming, else the one it starts from, ``policy.init`` (an SB3 PPO .zip) or
    a fresh network of ``policy.net_arch`` seeded from the run's seed; checked against the
    env's shapes either way."""
    pc = policy_config
    if files is not None:
        policy = Policy.from_bytes(files[POLICY_FILE], files.get(VECNORMALIZE_FILE))
    elif pc.init:
        policy = Policy.load_sb3(pc.init, pc.vecnormalize, env_id=env.env_id)
    else:
        policy = Policy.create(env.observation_space, env.action_space, env.env_id,
                               net_arch=pc.net_arch, activation=pc.activation,
                               seed=derive_seed(seed, "init"))
    policy.check_fits(env.obs_dim, env.act_dim, env.env_id)
    return policy


def search_dataset(train: TrainConfig, discount: float, segments, action_space) -> Dataset:
    """The rows and targets the settings make of an iteration's segments (in key order)."""
    return Dataset.from_segments(segments, discount, train.gae_lambda, train.target_spec(),
                                 action_space.low.astype(np.float64),
                                 action_space.high.astype(np.float64),
                                 only_better=train.segment_filter == "better")


def target_shift(data: Dataset) -> float:
    """How far the targets ask the policy to move: the root mean square of (target mean -
    policy mean) / policy std over the rows and action dimensions."""
    z = (data.target_mean - data.search_mean) / data.search_std
    return float(np.sqrt(np.mean(z ** 2)))


def noise_targets(data: Dataset, size: float, rng: np.random.Generator) -> Dataset:
    """The noise control's targets: the policy's mean plus N(0, (size * std)^2) per dimension,
    the policy's std; everything else (the rows, the value targets) as the search gave it."""
    z = rng.standard_normal(data.search_mean.shape)
    return dataclasses.replace(data, target_mean=data.search_mean + size * data.search_std * z,
                               target_std=data.search_std.copy())


def scaled_targets(data: Dataset, scale: float) -> Dataset:
    """The dataset with every target mean's displacement from the policy's mean scaled by
    ``scale`` (-1: the sign-flip control)."""
    return dataclasses.replace(
        data, target_mean=data.search_mean + scale * (data.target_mean - data.search_mean))


def iteration_targets(train: TrainConfig, discount: float, segments, action_space, seed: int,
                      iteration: int) -> tuple[Dataset, float, float]:
    """An iteration's rows with the targets the settings train on (the search's, scaled by
    ``train.target_scale``, or the noise control's), the search's own shift and the one
    trained on."""
    new = search_dataset(train, discount, segments, action_space)
    shift = trained_shift = target_shift(new)
    if train.target_scale != 1.0:
        new = scaled_targets(new, train.target_scale)
        trained_shift = target_shift(new)
    if train.target_noise > 0:
        new = noise_targets(new, train.target_noise,
                            np.random.default_rng(derive_seed(seed, "noise", iteration)))
        trained_shift = target_shift(new)
    return new, shift, trained_shift


class Learner:
    def __init__(self, policy: Policy, train: TrainConfig, discount: float,
                 aggregate: bool = False, seed: int = 0):
        """``discount``: the search's (its values and the GAE returns use one); ``aggregate``:
        train on every kept iteration's data (DAgger), not only this one's; ``seed``: the
        run's, from which the shuffling and the noise control's draws derive."""
        self.policy = policy
        self.train_config, self.discount = train, discount
        self.aggregate, self.seed = aggregate, seed
        self.update = PolicyUpdate(policy, train, seed=derive_seed(seed, "train"))
        self.datasets: list[tuple[int, Dataset]] = []  # (iteration, its data), when aggregating
        self.version = 0

    def get_weights(self) -> PolicyWeights:
        """The current weights, as the workers receive them."""
        return self.policy.to_weights(self.version)

    def train(self, segments, iteration: int, trajectories=None) -> TrainStats:
        """Train on the iteration's segments (already ordered by key) and, where the settings use
        them, its rollouts (ordered by trajectory index)."""
        s = self.train_config
        new, shift, trained_shift = iteration_targets(s, self.discount, segments,
                                                      self.policy.action_space, self.seed,
                                                      iteration)
        if self.aggregate:
            self.datasets.append((iteration, new))
            data = self.datasets[0][1]
            for _, d in self.datasets[1:]:
                data = data.concat(d)
        else:
            data = new
        current = np.arange(len(data)) >= len(data) - len(new)  # the rows this policy searched
        rollouts = None
        if trajectories and s.uses_rollouts:
            rollouts = RolloutData.from_trajectories(trajectories, self.policy.reward_scale,
                                                     self.discount, s.gae_lambda)
        self._before = (self.policy.get_weights(), copy.deepcopy(self.update.state_dict()),
                        self.version, list(self.datasets))
        losses = self.update.train(data, rollouts, current)
        self.version = iteration
        return TrainStats(
            # (a call whose every minibatch was skipped has no loss terms: nan)
            **{k: losses.get(k, float("nan")) for k in ("loss", "policy_loss", "kl", "entropy",
                                                        "value_loss", "grad_norm")},
            **{k: losses[k] for k in ("updates", "skipped_batches", "kl_old", "mean_shift_std",
                                      "target_shift_std", "policy_std")},
            ppo_loss=losses.get("ppo_loss"), trust_kl=losses.get("trust_kl"),
            anchor_kl=losses.get("anchor_kl"),
            dataset_size=len(data), new_rows=len(new),
            rollout_rows=len(rollouts) if rollouts is not None else 0,
            segments_better=float(np.mean([g.segment_advantage > 0 for g in segments])),
            target_shift=shift, trained_shift=trained_shift, learning_rate=s.learning_rate,
            unchanged=float(same_weights(self._before[0], self.policy.get_weights())))

    def revert(self) -> None:
        """Undo the last ``train``: the weights and optimizer state it started from (its
        iteration's data stays out of an aggregated dataset too)."""
        weights, update_state, version, datasets = self._before
        self.policy.set_weights(weights)
        self.update.load_state_dict(update_state)
        self.version, self.datasets = version, datasets

    # ------------------------------------------------------------------ checkpoint state
    def state_files(self) -> dict[str, bytes]:
        files = {}
        with tempfile.TemporaryDirectory() as tmp:
            path = self.policy.save_sb3(Path(tmp) / POLICY_FILE, self.update.optimizer)
            files[POLICY_FILE] = path.read_bytes()
            vn = vecnormalize_path(path)
            if vn.is_file():
                files[vn.name] = vn.read_bytes()
        buf = io.BytesIO()
        torch.save({"update": self.update.state_dict(), "version": self.version,
                    "weights": self.policy.get_weights()}, buf)
        files["learner.pt"] = buf.getvalue()
        if self.datasets:
            arrays = {}
            for i, (it, d) in enumerate(self.datasets):
                arrays.update({f"{i}/{k}": v for k, v in d.to_dict().items()})
                arrays[f"{i}/iteration"] = np.asarray(it)
            buf = io.BytesIO()
            np.savez(buf, **arrays)
            files["datasets.npz"] = buf.getvalue()
        return files

    def restore(self, files: dict[str, bytes]) -> None:
        try:
            state = torch.load(io.BytesIO(files["learner.pt"]), weights_only=False)
        except Exception as exc:
            raise CheckpointError(f"learner state is unreadable: {exc}") from None
        self.policy.set_weights(state["weights"])
        self.update.load_state_dict(state.get("update", state.get("trainer")))
        self.version = int(state["version"])
        self.datasets = []
        if "datasets.npz" in files:
            z = np.load(io.BytesIO(files["datasets.npz"]))
            count = len({k.split("/")[0] for k in z.files})
            for i in range(count):
                d = Dataset.from_dict({k.split("/", 1)[1]: z[k] for k in z.files
                                       if k.startswith(f"{i}/") and not k.endswith("/iteration")})
                self.datasets.append((int(z[f"{i}/iteration"]), d))
