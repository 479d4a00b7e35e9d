"""The residual learner (``train.learner: residual``): the run's initial policy frozen and a
correction beside it, refitted each iteration on every kept iteration's rows.

Why not the policy's own weights: regressing a converged policy moves its function everywhere
at once, and on Walker2d and Ant an update of a few hundredths of a std loses return over
whole episodes whichever way it points (docs/results.md, ``bench step``). The student that did
take the expert's gain there (``bench expert --residuals``) keeps the policy's units as they
are and adds the average of a few small networks regressed onto the targets' offsets, each
row's error weighted by how much the action matters at it. This learner is that student inside
POLISH's loop: the same interface as ``Learner`` (train, revert, weights, checkpoint files), so
the driver, the reference loop and the validation gate treat it alike.

- The policy it publishes is one SB3 actor of the initial policy's units plus
  ``residual_members`` x its width (``distillation.with_residuals``), the same shape from the
  first iteration (the members start at zero: the initial policy's function), so workers,
  checkpoints and ``polish-dist eval`` see one fixed network.
- Each iteration's rows are kept as absolute targets (the searching policy's mean moved by the
  search's offset), every iteration's together are the training set (DAgger's aggregation),
  and the correction is refitted from zero on them. An update the validation undoes keeps its
  iteration's rows: they label states of the policy still in use, and a correction needs many
  iterations' rows before it generalises (``bench step``: one iteration's 1,300 Walker2d rows
  give none, eight iterations' 13,700 one worth +346), which dropping a rejected iteration's
  rows would never let it reach.
- Refitted from zero, not from the kept correction: two refits of the same Walker2d rows land
  0.07 stds apart against a move of 0.09 from the policy in use, so each candidate carries a
  draw of its own fit; but a fit started from the kept correction keeps epoch 0 (the kept
  fit was chosen on the same held-out segments, so training on from it never beats it
  there), and the learner would stop learning at its first kept update (``bench refit
  --warm-start``, docs/results.md).
- A longer step is ``train.target_scale``, applied to each row's offset from its own searching
  policy before the fit (``iteration_targets``), as ``bench step --scales`` measures it. Not a
  multiplier on the fitted correction: after a kept update the new rows' targets already hold
  the kept correction, so the refit reproduces it there and a multiplier would scale it again
  each iteration (a target equal to the policy in use would move it by (scale - 1) times the
  kept correction; the test of this holds it to under a fifth of one).
- The value network is the initial policy's and is not trained (the search's leaves read it).
- The last fit's weights stay published after validation undid them (``candidate_weights``,
  in each checkpoint): ``algo.rollout_policy: candidate`` rolls it out, and the search around
  the policy in use labels its states, which rows of the policy in use's rollouts alone
  never reach (DAgger's rounds on the student's own states, online). Absolute targets keep
  such rows valid whichever policy is then in use.
"""

from __future__ import annotations

import io
import tempfile
from pathlib import Path

import numpy as np
import torch

from polish_dist.algorithm.learning.dataset import Dataset
from polish_dist.algorithm.learning.learner import POLICY_FILE, iteration_targets
from polish_dist.algorithm.learning.settings import TrainConfig
from polish_dist.algorithm.learning.train_stats import TrainStats
from polish_dist.algorithm.policy import Policy, PolicyWeights, vecnormalize_path
from polish_dist.errors import CheckpointError
from polish_dist.seeds import derive_seed

BASE_FILE = "base_policy.zip"  # the frozen initial policy, beside the checkpoint's policy.zip
ROWS_FILE = "residual_rows.npz"
CANDIDATE_FILE = "candidate.pt"  # the last fit's weights, kept or undone (``candidate_weights``)
# every HOLD_OUT-th segment's rows pick the epoch (whole segments: the held-out states are not
# the neighbours of training states along one search trajectory)
HOLD_OUT = 5
# the bench expert student's settings: its Adam rate, and the cap on a row's spread weight (a
# few rows where one action is worth much don't make the whole fit)
LEARNING_RATE = 1e-3
WEIGHT_CLIP = 5.0


def read_candidate(files: dict[str, bytes]) -> tuple[dict, int] | None:
    """A checkpoint's last fit as (weights, the iteration it was fitted at), None where it holds
    none (no fit yet, or another learner's checkpoint)."""
    if CANDIDATE_FILE not in files:
        return None
    saved = torch.load(io.BytesIO(files[CANDIDATE_FILE]), weights_only=False)
    return saved["weights"], int(saved["version"])


def segment_rows(segments) -> tuple[np.ndarray, np.ndarray]:
    """Each row's action spread (the std of its root candidates' Q) and its segment's index
    among ``segments``, in the rows' order."""
    return (np.concatenate([np.std(g.q, axis=1) for g in segments]),
            np.concatenate([np.full(len(g.obs), i) for i, g in enumerate(segments)]))


def fit_correction(base: Policy, obs: np.ndarray, targets: np.ndarray, spread: np.ndarray,
                   segment: np.ndarray, epochs: int, members: int, weigh_by: str, seed: int,
                   learning_rate: float = LEARNING_RATE, weight_clip: float = WEIGHT_CLIP,
                   start=None):
    """The correction beside ``base`` regressed onto absolute ``targets``: every HOLD_OUT-th
    segment held out to pick the epoch (all rows trained on when there are too few segments
    to hold any out), each row's error weighted by its spread when ``weigh_by`` is "spread"
    (alike where no row has any, as with one candidate in the noise control). Returns the
    ``distillation.Fit``. ``start``: the members to train on from (a kept correction's),
    by default fresh ones."""
    from polish_dist.algorithm.distillation import (Labelled, actor_widths, fit_residual,
                                                    loss_weights)

    held = segment % HOLD_OUT == HOLD_OUT - 1
    if held.all() or not held.any():
        held = np.zeros(len(obs), dtype=bool)
    weights = None
    scale = float(spread[~held].mean())
    if weigh_by == "spread" and scale > 0:
        weights = loss_weights(spread, scale, weight_clip)

    def part(mask):
        return Labelled(obs[mask], targets[mask],
                        weights=None if weights is None else weights[mask])

    train = part(~held)
    return fit_residual(base, train, part(held) if held.any() else train, epochs=epochs,
                        learning_rate=learning_rate, seed=seed, width=actor_widths(base)[0],
                        members=members, start=start)


def zero_residual(base: Policy, members: int) -> Policy:
    """``base`` as a residual actor whose members are all zero: the same function, the shape
    every later iteration's fit has."""
    from polish_dist.algorithm.distillation import _residual_net, actor_widths, with_residuals

    width = actor_widths(base)[0]
    with torch.random.fork_rng():
        torch.manual_seed(0)
        return with_residuals(base, [_residual_net(base, width) for _ in range(members)])


def adds_nothing(policy: Policy, base: Policy) -> bool:
    """Whether ``policy``, a residual actor of ``base``, is ``base``'s function: its members'
    columns of the head zero, its head bias and std ``base``'s (the units it adds then reach
    nothing, whatever their hidden weights: a fit from zero that keeps its epoch 0 differs
    from ``zero_residual`` there only)."""
    from polish_dist.algorithm.distillation import actor_widths

    w, own = policy.torch.state_dict(), base.torch.state_dict()
    width = actor_widths(base)[-1]
    return bool((w["action_net.weight"][:, width:] == 0).all()
                and torch.equal(w["action_net.bias"], own["action_net.bias"])
                and torch.equal(w["log_std"], own["log_std"]))


class ResidualLearner:
    def __init__(self, base: Policy, train: TrainConfig, discount: float, seed: int = 0):
        """``base``: the run's initial policy (a resumed run's is in its checkpoint's
        ``BASE_FILE``; ``restore`` puts it back)."""
        self.train_config, self.discount, self.seed = train, discount, seed
        self._set_base(base)
        # (iteration, its rows, each row's action spread, its segment's index in the iteration)
        self.parts: list[tuple[int, Dataset, np.ndarray, np.ndarray]] = []
        self.version = 0
        self.candidate: tuple[dict, int] | None = None  # the last fit's (weights, version)

    def _set_base(self, base: Policy) -> None:
        from polish_dist.algorithm.distillation import residual_width

        residual_width(base, 1, 1)  # refuses an actor whose layers differ in width, in one line
        self.base = base
        self.policy = zero_residual(base, self.train_config.residual_members)

    def get_weights(self) -> PolicyWeights:
        return self.policy.to_weights(self.version)

    def candidate_weights(self) -> PolicyWeights:
        """The last fit's weights even where validation undid them (the policy in use's before
        any fit): what ``algo.rollout_policy: candidate`` rolls out. Its version is its fit's
        iteration, apart from every other weights' (workers cache by it)."""
        if self.candidate is None:
            return self.get_weights()
        weights, version = self.candidate
        p = self.policy
        return PolicyWeights(weights, p.activation, p.obs_norm, p.reward_scale, version)

    def train(self, segments, iteration: int, trajectories=None) -> TrainStats:
        s = self.train_config
        new, shift, trained_shift = iteration_targets(s, self.discount, segments,
                                                      self.policy.action_space, self.seed,
                                                      iteration)
        self._before = (self.policy.get_weights(), self.version)
        was_base = adds_nothing(self.policy, self.base)
        self.parts.append((iteration, new, *segment_rows(segments)))
        obs, targets, spread, segment = self.rows()
        fit = fit_correction(self.base, obs, targets, spread, segment, s.residual_epochs,
                             s.residual_members, s.weigh_by,
                             derive_seed(self.seed, "residual", iteration))
        before = self.policy.numpy()
        self.policy.set_weights(fit.student.get_weights())
        self.version = iteration
        self.candidate = (self.policy.get_weights(), iteration)
        # (each fit starts from fresh members, so its weights never equal the kept ones: only
        # its function can be the policy in use's, the initial policy's before anything is kept)
        unchanged = was_base and adds_nothing(self.policy, self.base)
        return self._stats(new, before, fit, len(obs), shift, trained_shift, segments,
                           unchanged)

    def rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every iteration's rows (a rejected one's stay) as a fit sees them: states, absolute
        targets (the searching policy's mean, ``search_mean``, moved by the offset), each row's
        action spread and its segment's index within its iteration."""
        return (np.concatenate([p[1].obs for p in self.parts]),
                np.concatenate([p[1].target_mean for p in self.parts]),
                np.concatenate([p[2] for p in self.parts]),
                np.concatenate([p[3] for p in self.parts]))

    def kept_members(self):
        """The policy in use's correction as its members (``distillation.residual_members``):
        what a fit started from it would train on from (``bench refit --warm-start``)."""
        from polish_dist.algorithm.distillation import residual_members

        return residual_members(self.policy, self.base, self.train_config.residual_members)

    def _stats(self, new: Dataset, before, fit, size: int, shift: float, trained_shift: float,
               segments, unchanged: bool) -> TrainStats:
        """The policy update's report, in its names: the fit's held-out error as the loss, how
        far the policy moved on this iteration's rows."""
        after = self.policy.numpy()
        old_mean, mean = before.mean(new.obs), after.mean(new.obs)
        std = before.std
        moved = np.abs(mean - old_mean) / std
        kl_old = float(np.mean(np.sum(0.5 * ((mean - old_mean) / std) ** 2, axis=-1)))
        nan = float("nan")
        return TrainStats(
            loss=fit.held_out_error, policy_loss=fit.held_out_error, kl=nan, entropy=nan,
            value_loss=nan, grad_norm=nan, updates=fit.epoch, skipped_batches=0,
            kl_old=kl_old, mean_shift_std=float(moved.mean()),
            target_shift_std=float(np.mean(np.abs(new.target_mean - old_mean) / std)),
            policy_std=float(np.mean(after.std)), dataset_size=size, new_rows=len(new),
            rollout_rows=0,
            segments_better=float(np.mean([g.segment_advantage > 0 for g in segments])),
            target_shift=shift, trained_shift=trained_shift,
            learning_rate=LEARNING_RATE,
            unchanged=float(unchanged))

    def revert(self) -> None:
        """Undo the last ``train``'s correction (its iteration's rows stay: see the module)."""
        weights, self.version = self._before
        self.policy.set_weights(weights)

    # ------------------------------------------------------------------ checkpoint state
    def state_files(self) -> dict[str, bytes]:
        files = {}
        with tempfile.TemporaryDirectory() as tmp:
            for name, policy in ((POLICY_FILE, self.policy), (BASE_FILE, self.base)):
                path = policy.save_sb3(Path(tmp) / name)
                files[name] = path.read_bytes()
                vn = vecnormalize_path(path)
                if vn.is_file():
                    files[vn.name] = vn.read_bytes()
        arrays = {"version": np.asarray(self.version)}
        for i, (it, d, spread, segment) in enumerate(self.parts):
            arrays.update({f"{i}/{k}": v for k, v in d.to_dict().items()})
            arrays.update({f"{i}/iteration": np.asarray(it), f"{i}/spread": spread,
                           f"{i}/segment": segment})
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        files[ROWS_FILE] = buf.getvalue()
        if self.candidate is not None:
            buf = io.BytesIO()
            torch.save({"weights": self.candidate[0], "version": self.candidate[1]}, buf)
            files[CANDIDATE_FILE] = buf.getvalue()
        return files

    def restore(self, files: dict[str, bytes]) -> None:
        try:
            base = Policy.from_bytes(files[BASE_FILE],
                                     files.get(vecnormalize_path(Path(BASE_FILE)).name))
            policy = Policy.from_bytes(files[POLICY_FILE],
                                       files.get(vecnormalize_path(Path(POLICY_FILE)).name))
            z = np.load(io.BytesIO(files[ROWS_FILE]))
            candidate = read_candidate(files)
        except Exception as exc:
            raise CheckpointError(f"residual learner state is unreadable: {exc}") from None
        self._set_base(base)
        self.policy.set_weights(policy.get_weights())
        self.version = int(z["version"])
        self.candidate = candidate
        self.parts = []
        count = len({k.split("/")[0] for k in z.files if "/" in k})
        for i in range(count):
            fields = {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith(f"{i}/")}
            self.parts.append((int(fields.pop("iteration")), Dataset.from_dict(fields),
                               fields.pop("spread"), fields.pop("segment")))
