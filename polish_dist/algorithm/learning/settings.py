"""The learner's settings (no torch here: configs are read where torch isn't needed)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from polish_dist.errors import need as check


@dataclass(frozen=True)
class TrainConfig:
    learning_rate: float = 3e-4
    adam_eps: float = 1e-5
    batch_size: int = 1024
    epochs: int = 10
    max_grad_norm: float = 0.5
    # The paper's loss is KL + H (entropy_coef 1), the cross-entropy to the target, which only
    # ever shrinks the policy's std; 0 trains on the KL alone, so the std follows the target's.
    entropy_coef: float = 0.0
    value_coef: float = 0.5
    value_clip: float | None = 0.2  # PPO2-style clip of the value update; None: no clip
    gae_lambda: float = 0.95
    # The target the policy imitates at each searched root (learning/targets.py): weights over
    # the K searched actions from their visit counts (the paper's) or their Q values, and the
    # Gaussian's form: the weighted fit of the actions (the paper's) or the policy shifted by
    # what the weights prefer.
    target: str = "q"
    target_form: str = "shift"
    target_temperature: float = 1.0  # q weights: softmax(A / (temperature * std of root Q))
    target_clip: bool = True  # compare the searched actions as the env receives them (clipped)
    target_std: str = "fit"  # the target's std: from the weights, or the policy's own
    # Which segments' targets are trusted: all ("all"), or only those whose search trajectory
    # did better than the policy's mean action from the same start ("better": segment_advantage
    # > 0, real rewards plus the value of where each ended); the other segments' states get the
    # policy itself as their target, which holds the policy where the search found nothing.
    segment_filter: str = "all"
    # Trust region: kl_coef * KL(pi_old || pi), pi_old the policy before this iteration's
    # training, on the searched states. 0 turns it off.
    kl_coef: float = 0.0
    # Anchor: anchor_coef * KL(pi_old || pi) on every state of the iteration's own rollouts,
    # not only the searched ones, so that following a target where the search looked doesn't
    # move the policy where it didn't (PLATO / Mirror Descent GPS keep the teacher's student
    # close the same way). 0 turns it off.
    anchor_coef: float = 0.0
    # What the value network learns from: GAE returns along the search's trajectories
    # ("search"), along the policy's own rollouts ("rollouts", where the policy goes), or both.
    value_data: str = "search"
    # The authors' hybrid: PPO's clipped surrogate on the policy's own rollouts beside the
    # search target, with this weight (0: POLISH alone).
    ppo_coef: float = 0.0
    # The noise control (docs/results.md): every target replaced by the policy's mean plus
    # Gaussian noise of this size in units of the policy's std (its std kept), the search's
    # evidence ignored. Set it to a POLISH run's measured train/target_shift, the search's
    # own shift in the same units, to see what a held-out check does with a step of that size
    # in no particular direction. 0: off.
    target_noise: float = 0.0
    # Every target's displacement from the policy's mean multiplied by this, after the search:
    # -1 is the sign-flip control (the search's own per-state offsets, same size and structure,
    # opposite direction), which tells a direction a student follows from a step of that shape
    # that the validation merely lets through. 1: the search's targets as they are.
    target_scale: float = 1.0
    # What to do with a non-finite loss or gradient: "stop" the run, or "skip" the minibatch.
    on_nonfinite: str = "stop"
    # Who learns the targets. "policy": the policy's own weights, by the loss above. "residual"
    # (learning/residual_learner.py): the run's initial policy frozen and a correction beside
    # it, refitted each iteration on every iteration's rows (the distillation student that
    # took the expert's gain over whole episodes where the policy's own regression took none):
    # residual_members networks of the actor's shape regressed onto the targets' offsets (Adam
    # at 1e-3), up to residual_epochs epochs, the epoch best on every 5th segment held out
    # kept; each row's error weighted by its action spread (weigh_by: "spread", the std of its
    # root candidates' Q over the rows' mean, capped at 5). A longer step is target_scale:
    # each row's offset from its own searching policy scaled before the fit (a multiplier on
    # the fitted correction would scale the kept iterations' correction again each time). The
    # value network is the initial policy's, not trained.
    learner: str = "policy"
    residual_members: int = 5
    residual_epochs: int = 200
    weigh_by: str = "none"

    def __post_init__(self):
        def need(ok, key, why):
            check(ok, f"train.{key}", getattr(self, key), why)

        need(self.learning_rate > 0, "learning_rate", "must be > 0")
        need(self.adam_eps > 0, "adam_eps", "must be > 0")
        need(self.batch_size >= 1, "batch_size", "must be >= 1")
        need(self.epochs >= 1, "epochs", "must be >= 1")
        need(self.max_grad_norm > 0, "max_grad_norm", "must be > 0")
        need(self.value_coef >= 0, "value_coef", "must be >= 0")
        need(self.value_clip is None or self.value_clip > 0, "value_clip", "must be > 0 or null")
        need(0 <= self.gae_lambda <= 1, "gae_lambda", "must be in [0, 1]")
        need(self.on_nonfinite in ("stop", "skip"), "on_nonfinite", "must be 'stop' or 'skip'")
        need(self.target in ("visits", "q", "taken"), "target", "must be 'visits', 'q' or 'taken'")
        need(self.target_form in ("fit", "shift"), "target_form", "must be 'fit' or 'shift'")
        need(self.target_temperature > 0, "target_temperature", "must be > 0")
        need(self.target_std in ("fit", "policy"), "target_std", "must be 'fit' or 'policy'")
        need(self.kl_coef >= 0, "kl_coef", "must be >= 0")
        need(self.anchor_coef >= 0, "anchor_coef", "must be >= 0")
        need(self.segment_filter in ("all", "better"), "segment_filter",
             "must be 'all' or 'better'")
        need(self.value_data in ("search", "rollouts", "both"), "value_data",
             "must be 'search', 'rollouts' or 'both'")
        need(self.ppo_coef >= 0, "ppo_coef", "must be >= 0")
        need(self.target_noise >= 0, "target_noise", "must be >= 0")
        need(self.learner in ("policy", "residual"), "learner", "must be 'policy' or 'residual'")
        need(self.residual_members >= 1, "residual_members", "must be >= 1")
        need(self.residual_epochs >= 1, "residual_epochs", "must be >= 1")
        need(self.weigh_by in ("none", "spread"), "weigh_by", "must be 'none' or 'spread'")
        if self.learner == "residual":  # the terms of the policy's own update don't apply
            for key in ("ppo_coef", "kl_coef", "anchor_coef"):
                need(getattr(self, key) == 0, key, "must be 0 with train.learner = residual "
                     "(the policy's own update's term; the residual learner has none)")
        else:
            need(self.weigh_by == "none", "weigh_by",
                 "weighs the residual learner's rows: needs train.learner = residual")

    @property
    def uses_rollouts(self) -> bool:
        """Whether training reads the policy's own rollouts (the hybrid's PPO term, V fitted on
        them, or the anchor), which the driver then sends the learner beside the search's
        data."""
        return self.ppo_coef > 0 or self.value_data != "search" or self.anchor_coef > 0

    def target_spec(self):
        from polish_dist.algorithm.learning.targets import TargetSpec

        return TargetSpec(self.target, self.target_form, self.target_temperature,
                          self.target_clip, self.target_std)

    def to_dict(self) -> dict:
        return asdict(self)
