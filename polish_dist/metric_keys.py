"""Every metric's name, defined once: what ``metrics.jsonl`` and TensorBoard hold, written by the
run (``metrics.iteration_metrics``, ``distributed/telemetry.py``, the driver) and by PPO
(``studies/ppo.py``), and read back by the studies and the CLI through these same names, so a
renamed metric is renamed everywhere or fails to import. ``tests/test_metric_keys.py`` checks
that every name a run or a PPO run is said to write here is in its metrics file.
"""

from __future__ import annotations


# env_steps/: env steps this iteration and so far: real (rollouts, validation) and simulated (search, guard)
ENV_STEPS_REAL_TOTAL = "env_steps/real_total"
ENV_STEPS_ROLLOUT = "env_steps/rollout"
ENV_STEPS_SEARCH = "env_steps/search"
ENV_STEPS_SEARCH_TOTAL = "env_steps/search_total"
ENV_STEPS_TOTAL = "env_steps/total"
ENV_STEPS_VALIDATION = "env_steps/validation"

# eval/: the policy's mean action on the evaluation episodes (the same reset seeds in every run)
EVAL_RETURN_MEAN = "eval/return_mean"
EVAL_RETURN_STD = "eval/return_std"

# rollout/: the iteration's rollouts of the policy (PPO: its last training episodes)
ROLLOUT_LENGTH_MEAN = "rollout/length_mean"
# the version of the weights they rolled out (its fit's iteration; 0: the initial policy): the
# policy in use's, or under ``algo.rollout_policy: candidate`` the last fit's, kept or undone
ROLLOUT_POLICY_VERSION = "rollout/policy_version"
ROLLOUT_RETURN_MEAN = "rollout/return_mean"

# search/: the iteration's segments: the search against the policy from the same starts, the guard, the search's calls
SEARCH_ACCEPTED_SHARE = "search/accepted_share"
SEARCH_CALLS = "search/calls"
SEARCH_DRIVER_BUSY_SHARE = "search/driver_busy_share"
SEARCH_DRIVER_CALL_S = "search/driver_call_s"
SEARCH_ENV_STEPS = "search/env_steps"
SEARCH_GUARD_ENV_STEPS = "search/guard_env_steps"
SEARCH_IMPROVEMENT_MEAN = "search/improvement_mean"
SEARCH_IMPROVEMENT_OVER_MEAN_ACTION = "search/improvement_over_mean_action"
SEARCH_IMPROVEMENT_OVER_MEAN_ACTION_PCT = "search/improvement_over_mean_action_pct"
SEARCH_IMPROVEMENT_STD = "search/improvement_std"
SEARCH_KL_MEAN = "search/kl_mean"
SEARCH_POLICY_MEAN_ACTION_RETURN_MEAN = "search/policy_mean_action_return_mean"
SEARCH_POLICY_RETURN_MEAN = "search/policy_return_mean"
SEARCH_RETRIES = "search/retries"
SEARCH_RETURN_MEAN = "search/return_mean"
SEARCH_RETURN_TO_GO_GAIN = "search/return_to_go_gain"
SEARCH_SEGMENT_ADVANTAGE_MEAN = "search/segment_advantage_mean"
SEARCH_SEGMENTS = "search/segments"
SEARCH_SEGMENTS_BETTER = "search/segments_better"
SEARCH_TIMEOUTS = "search/timeouts"
SEARCH_WORKER_FAILURES = "search/worker_failures"

# segments/: per segment, in the JSON line only (lists): search seconds, release and finish times, worker
SEGMENTS_FINISHED = "segments/finished"
SEGMENTS_RECEIVED = "segments/received"
SEGMENTS_RELEASE = "segments/release"
SEGMENTS_SECONDS = "segments/seconds"
SEGMENTS_WORKER = "segments/worker"

# time/: wall-clock seconds of each phase, and the ideal schedule's
TIME_BROADCAST_S = "time/broadcast_s"
TIME_CHECKPOINT_S = "time/checkpoint_s"
TIME_EVAL_S = "time/eval_s"
TIME_HANDOFF_S = "time/handoff_s"
TIME_IDEAL_ROLLOUT_SEARCH_S = "time/ideal_rollout_search_s"
TIME_ITERATION_S = "time/iteration_s"
TIME_PPO_ROLLOUT_S = "time/ppo_rollout_s"
TIME_PPO_UPDATE_S = "time/ppo_update_s"
TIME_RAY_OVERHEAD_S = "time/ray_overhead_s"
TIME_RAY_OVERHEAD_SHARE = "time/ray_overhead_share"
TIME_ROLLOUT_S = "time/rollout_s"
TIME_RUN_CLOCK_S = "time/run_clock_s"
TIME_SEARCH_OVERHEAD_S = "time/search_overhead_s"
TIME_SEARCH_S = "time/search_s"
TIME_SEGMENT_MAX_S = "time/segment_max_s"
TIME_SEGMENT_MEAN_S = "time/segment_mean_s"
TIME_SEGMENT_P50_S = "time/segment_p50_s"
TIME_SEGMENT_TOTAL_S = "time/segment_total_s"
TIME_TRAIN_S = "time/train_s"
TIME_VALIDATION_S = "time/validation_s"
TIME_WALL_CLOCK_S = "time/wall_clock_s"

# train/: the training call (``TrainStats``' fields, ``train/<field>``) and the keep-or-undo decision
TRAIN_ACCEPTED = "train/accepted"
TRAIN_DATASET_SIZE = "train/dataset_size"
TRAIN_TARGET_SHIFT = "train/target_shift"
TRAIN_TRAINED_SHIFT = "train/trained_shift"
TRAIN_UNCHANGED = "train/unchanged"
TRAIN_VALIDATION_CHECKS = "train/validation_checks"
TRAIN_VALIDATION_KEPT = "train/validation_kept"

# validation/: the validation episodes' means: the candidate's and the policy in use's; and
# how many episodes each ran (the draw's, with the confirmation's where one was run)
VALIDATION_EPISODES = "validation/episodes"
VALIDATION_INCUMBENT_MEAN = "validation/incumbent_mean"
VALIDATION_RETURN_MEAN = "validation/return_mean"

# + a ``TrainStats`` field: the training call's scalars (defined with it, in the algorithm)
from polish_dist.algorithm.learning.train_stats import TRAIN_PREFIX  # noqa: E402


# What each writer puts in every iteration's metrics.jsonl row (iteration 0 aside).
PPO_KEYS = frozenset({EVAL_RETURN_MEAN, EVAL_RETURN_STD, ROLLOUT_RETURN_MEAN, TIME_WALL_CLOCK_S,
                      TIME_PPO_ROLLOUT_S, TIME_PPO_UPDATE_S, ENV_STEPS_REAL_TOTAL,
                      ENV_STEPS_TOTAL})
# PPO under POLISH's validation gate adds its checks
GATED_PPO_KEYS = PPO_KEYS | {ENV_STEPS_VALIDATION, TRAIN_VALIDATION_CHECKS,
                             TRAIN_VALIDATION_KEPT}
TENSORBOARD_ONLY = frozenset({TIME_CHECKPOINT_S})
# a POLISH run (``polish-dist run``): everything else here
RUN_KEYS = frozenset(v for k, v in list(globals().items())
                     if k.isupper() and isinstance(v, str) and v != TRAIN_PREFIX) - (
    {TIME_PPO_ROLLOUT_S, TIME_PPO_UPDATE_S, TRAIN_VALIDATION_CHECKS, TRAIN_VALIDATION_KEPT}
    | TENSORBOARD_ONLY)
