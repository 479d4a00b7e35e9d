"""What one training call reports: typed, so that the learner, the driver's telemetry and the
reference loop read the same names (``train/<field>`` in the metrics). No torch here: the
driver and the metrics read it."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

# The training call's metrics are ``train/<field>`` (``metric_keys.py`` names the ones the
# studies read); defined here because the algorithm imports nothing above it.
TRAIN_PREFIX = "train/"


def train_key(field: str) -> str:
    """The metric of ``TrainStats.<field>``."""
    return TRAIN_PREFIX + field


@dataclass
class TrainStats:
    # the loss terms, each the mean over the call's minibatch updates
    loss: float
    policy_loss: float
    kl: float  # to the targets
    entropy: float
    value_loss: float
    grad_norm: float
    updates: int
    skipped_batches: int  # minibatches a non-finite value made it skip (train.on_nonfinite)
    # how far the call moved the policy on the iteration's searched states, against how far
    # the targets asked (mean |shift| in units of the old std), and the std it left
    kl_old: float  # KL(pi_old || pi) after the call
    mean_shift_std: float
    target_shift_std: float
    policy_std: float
    # the data
    dataset_size: int
    new_rows: int  # this iteration's (an aggregated dataset holds earlier ones too)
    rollout_rows: int
    segments_better: float  # the share of segments whose search beat the mean action
    target_shift: float  # the search's shift, RMS of (target - mean) / std
    trained_shift: float  # what was trained on (the noise control's when it is on)
    learning_rate: float
    ppo_loss: float | None = None  # the authors' hybrid (train.ppo_coef > 0)
    trust_kl: float | None = None  # the trust region's term (train.kl_coef > 0)
    anchor_kl: float | None = None  # the anchor's, on the rollouts' states (train.anchor_coef)
    compute_s: float | None = None  # the learner's compute (the actor's call adds transfers)
    # 1.0 when the call handed back the policy it started from (its weights, or for the
    # residual learner its function: a fit from zero that kept its epoch 0 while nothing was
    # kept yet): no candidate, so the validation has nothing to check and is skipped
    unchanged: float = 0.0

    def row(self) -> dict:
        """The metrics row's ``train/`` scalars (absent terms left out)."""
        return {train_key(k): v for k, v in dataclasses.asdict(self).items() if v is not None}
