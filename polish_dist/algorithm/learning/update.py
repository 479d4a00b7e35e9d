"""The policy update: minibatch Adam on KL(pi || target) + entropy_coef * H(pi) (+ a trust
region KL(pi_old || pi), + PPO on the policy's own rollouts) plus the clipped value loss.
The learner (``learner.py``) decides what data it sees; this module only minimises the loss."""

from __future__ import annotations

import copy
import math

import numpy as np
import torch

from polish_dist.errors import NumericalError
from polish_dist.algorithm.learning.dataset import Dataset, RolloutData
from polish_dist.algorithm.learning.losses import clipped_value_loss, gaussian_entropy, gaussian_kl
from polish_dist.algorithm.learning.settings import TrainConfig
from polish_dist.algorithm.policy import Policy

# PPO's clip of the probability ratio (the authors' hybrid, train.ppo_coef), as SB3's default.
PPO_CLIP = 0.2


class PolicyUpdate:
    """Owns the optimizer and the shuffling RNG; both go into checkpoints for an exact resume."""

    def __init__(self, policy: Policy, settings: TrainConfig, seed: int = 0):
        self.policy = policy
        self.s = settings
        self.optimizer = torch.optim.Adam(policy.torch.parameters(), lr=settings.learning_rate,
                                          eps=settings.adam_eps)
        self.rng = np.random.default_rng(seed)

    def _forward(self, obs: torch.Tensor):
        p = self.policy.torch
        features = p.extract_features(obs)
        if p.share_features_extractor:
            latent_pi, latent_vf = p.mlp_extractor(features)
        else:
            pi_f, vf_f = features
            latent_pi = p.mlp_extractor.forward_actor(pi_f)
            latent_vf = p.mlp_extractor.forward_critic(vf_f)
        return p.action_net(latent_pi), p.log_std, p.value_net(latent_vf).squeeze(-1)

    def losses(self, batch: dict[str, torch.Tensor],
               rollout: dict[str, torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
        s = self.s
        mean, log_std, value = self._forward(batch["obs"])
        kl = gaussian_kl(mean, log_std, batch["target_mean"], batch["target_log_std"]).mean()
        entropy = gaussian_entropy(log_std).mean()
        policy_loss = kl + s.entropy_coef * entropy
        out = {"kl": kl, "entropy": entropy}
        if s.kl_coef > 0 and "old_mean" in batch:
            # KL(pi_old || pi): the trust region around the policy the search used.
            trust = gaussian_kl(batch["old_mean"], batch["old_log_std"], mean,
                                log_std.expand_as(mean)).mean()
            policy_loss = policy_loss + s.kl_coef * trust
            out["trust_kl"] = trust
        values, old, targets = [], [], []
        if s.value_data in ("search", "both") or rollout is None:
            values.append(value), old.append(batch["old_value"])
            targets.append(batch["value_target"])
        loss = policy_loss
        if rollout is not None:
            r_mean, r_log_std, r_value = self._forward(rollout["obs"])
            if s.value_data in ("rollouts", "both"):
                values.append(r_value), old.append(rollout["old_value"])
                targets.append(rollout["value_target"])
            if s.ppo_coef > 0:
                z = (rollout["actions"] - r_mean) / torch.exp(r_log_std)
                logp = (-0.5 * z**2 - r_log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
                ratio = torch.exp(logp - rollout["old_log_prob"])
                adv = rollout["advantage"]
                if len(adv) > 1:
                    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                surrogate = torch.min(ratio * adv,
                                      torch.clamp(ratio, 1 - PPO_CLIP, 1 + PPO_CLIP) * adv)
                ppo_loss = -surrogate.mean()
                loss = loss + s.ppo_coef * ppo_loss
                out["ppo_loss"] = ppo_loss
            if s.anchor_coef > 0:
                anchor = gaussian_kl(rollout["old_mean"], rollout["old_log_std"], r_mean,
                                     r_log_std.expand_as(r_mean)).mean()
                loss = loss + s.anchor_coef * anchor
                out["anchor_kl"] = anchor
        value_loss = clipped_value_loss(torch.cat(values), torch.cat(old), torch.cat(targets),
                                        s.value_clip)
        loss = loss + s.value_coef * value_loss
        out.update(loss=loss, policy_loss=policy_loss, value_loss=value_loss)
        return out

    def tensors(self, data: Dataset, current: np.ndarray | None = None) -> dict[str, torch.Tensor]:
        """The rows as tensors, with the pre-iteration policy's outputs (``old_mean``,
        ``old_log_std``: the trust region's centre) and the targets as the policy will be
        trained toward them: for the rows it searched itself (``current``, default all) the
        search's displacement applied to its own mean and log-std, for older rows (aggregation)
        the targets as they are."""
        as_tensor = lambda v: torch.as_tensor(np.asarray(v), dtype=torch.float32)  # noqa: E731
        out = {"obs": as_tensor(self._normalised(data.obs)),
               "old_value": as_tensor(data.old_value), "value_target": as_tensor(data.value_target)}
        mask = np.ones(len(data), dtype=bool) if current is None else np.asarray(current, bool)
        with torch.no_grad():
            old_mean, old_log_std, _ = self._forward(out["obs"])
            old_log_std = old_log_std.detach().clone().expand_as(old_mean)
        rows = torch.as_tensor(mask)[:, None]
        shift = np.where(mask[:, None], data.target_mean - data.search_mean, 0.0)
        log_ratio = np.where(mask[:, None], np.log(data.target_std / data.search_std), 0.0)
        out["target_mean"] = torch.where(rows, old_mean + as_tensor(shift),
                                         as_tensor(data.target_mean))
        out["target_log_std"] = torch.where(rows, old_log_std + as_tensor(log_ratio),
                                            as_tensor(np.log(data.target_std)))
        out["old_mean"], out["old_log_std"] = old_mean, old_log_std
        return out

    def _normalised(self, obs: np.ndarray) -> np.ndarray:
        return self.policy.obs_norm(obs) if self.policy.obs_norm is not None else obs

    def rollout_tensors(self, data: RolloutData) -> dict[str, torch.Tensor]:
        arrays = data.to_dict()
        arrays["obs"] = self._normalised(data.obs)
        out = {k: torch.as_tensor(np.asarray(v), dtype=torch.float32) for k, v in arrays.items()}
        if self.s.anchor_coef > 0:  # the anchor's centre: the policy before this training
            with torch.no_grad():
                old_mean, old_log_std, _ = self._forward(out["obs"])
            out["old_mean"] = old_mean
            out["old_log_std"] = old_log_std.detach().clone().expand_as(old_mean)
        return out

    def losses_on(self, data: Dataset) -> dict[str, float]:
        """The losses against the targets as the search computed them (absolute, so that a
        policy trained toward them shows its distance shrinking)."""
        with torch.no_grad():
            tensors = self.tensors(data, current=np.zeros(len(data), dtype=bool))
            return {k: float(v) for k, v in self.losses(tensors).items()}

    def train(self, data: Dataset, rollouts: RolloutData | None = None,
              current: np.ndarray | None = None) -> dict[str, float]:
        """``epochs`` passes of shuffled minibatches; returns mean losses and the update count.

        ``rollouts``: the policy's own rollouts, for the value function and PPO (as the settings
        say); split into as many minibatches per epoch as the search data. ``current``: which
        rows the policy being trained searched (see ``tensors``)."""
        if len(data) == 0:
            raise ValueError("empty dataset")
        s = self.s
        if s.on_nonfinite == "stop":  # (skip mode skips the minibatches they poison)
            for name in ("obs", "target_mean", "target_std", "old_value", "value_target"):
                if not np.isfinite(getattr(data, name)).all():
                    raise NumericalError(f"non-finite values in the dataset's {name!r}")
        tensors = self.tensors(data, current)
        use_rollouts = rollouts is not None and len(rollouts) > 0 and s.uses_rollouts
        r_tensors = self.rollout_tensors(rollouts) if use_rollouts else None
        if s.on_nonfinite == "stop" and r_tensors is not None:
            for name, t in r_tensors.items():
                if not torch.isfinite(t).all():
                    raise NumericalError(f"non-finite values in the rollouts' {name!r}")
        n = len(data)
        sums: dict[str, float] = {}
        updates = skipped = 0
        params = list(self.policy.torch.parameters())
        batches = math.ceil(n / s.batch_size)
        for _ in range(s.epochs):
            order = self.rng.permutation(n)
            r_chunks = (np.array_split(self.rng.permutation(len(rollouts)), batches)
                        if use_rollouts else [None] * batches)
            for b, start in enumerate(range(0, n, s.batch_size)):
                idx = torch.as_tensor(order[start : start + s.batch_size])
                batch = {k: v[idx] for k, v in tensors.items()}
                r_batch = None
                if r_chunks[b] is not None and len(r_chunks[b]):
                    r_idx = torch.as_tensor(r_chunks[b])
                    r_batch = {k: v[r_idx] for k, v in r_tensors.items()}
                out = self.losses(batch, r_batch)
                where = None
                if not torch.isfinite(out["loss"]):
                    where = "loss"
                else:
                    self.optimizer.zero_grad(set_to_none=True)
                    out["loss"].backward()
                    grad_norm = torch.nn.utils.clip_grad_norm_(params, s.max_grad_norm)
                    if not torch.isfinite(grad_norm):
                        where = "gradients"
                    else:
                        where = self._step_or_roll_back(params)
                if where is not None:
                    if s.on_nonfinite == "stop":
                        raise NumericalError(f"non-finite {where} in training (update {updates}, "
                                             "weights left at their last finite values)")
                    skipped += 1
                    continue
                updates += 1
                for k, v in out.items():
                    sums[k] = sums.get(k, 0.0) + v.item()
                sums["grad_norm"] = sums.get("grad_norm", 0.0) + float(grad_norm)
        stats = {k: v / max(updates, 1) for k, v in sums.items()}
        stats.update(updates=updates, skipped_batches=skipped)
        stats.update(self._movement(tensors))
        return stats

    def _movement(self, tensors) -> dict[str, float]:
        """How far this training moved the policy, and how far the targets asked it to move
        (mean |shift| in units of the old std), on the iteration's searched states."""
        with torch.no_grad():
            mean, log_std, _ = self._forward(tensors["obs"])
            old_mean, old_log_std = tensors["old_mean"], tensors["old_log_std"]
            old_std = torch.exp(old_log_std)
            kl_old = gaussian_kl(old_mean, old_log_std, mean, log_std.expand_as(mean))
            return {
                "kl_old": float(kl_old.mean()),
                "mean_shift_std": float(((mean - old_mean).abs() / old_std).mean()),
                "target_shift_std": float(((tensors["target_mean"] - old_mean).abs()
                                           / old_std).mean()),
                "policy_std": float(torch.exp(log_std).mean()),
            }

    def _step_or_roll_back(self, params) -> str | None:
        """One optimizer step; if it leaves a non-finite weight, undo it (weights and Adam's
        moments) and return "weights"."""
        saved_params = [p.detach().clone() for p in params]
        saved_opt = copy.deepcopy(self.optimizer.state_dict())
        self.optimizer.step()
        if all(torch.isfinite(p).all() for p in params):
            return None
        with torch.no_grad():
            for p, old in zip(params, saved_params):
                p.copy_(old)
        self.optimizer.load_state_dict(saved_opt)
        return "weights"

    def state_dict(self) -> dict:
        return {"optimizer": self.optimizer.state_dict(), "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        self.optimizer.load_state_dict(state["optimizer"])
        self.rng.bit_generator.state = state["rng"]
