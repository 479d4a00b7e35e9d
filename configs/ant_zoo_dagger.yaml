# The recipe measured best on the walking Ant start (policies/Ant-v5-zoo, rl-zoo3's tuned PPO):
# 5 seeds end at 5147 ± 148 from the start's 3566 (+44%), above the gated PPO continued from
# the same start and above the noise and sign-flip controls, p < 0.001 each (docs/results.md,
# "Labels at the candidate's own states"). t = 1: every state of the candidate's 2 rollouts
# searched once (K = 128 candidates, each valued by 4 mean-action steps plus V) around the
# policy in use; a correction refitted beside the frozen start on every iteration's rows (the
# residual learner); the candidate rolled out even where validation undid it, so the search
# labels the states its correction leads to. 15 iterations: 65-106 minutes a seed on 1 core.
#   polish-dist run --config configs/ant_zoo_dagger.yaml --workers 2
extends: ant_dagger.yaml
policy:
  init: policies/Ant-v5-zoo/ppo.zip
algo:
  iterations: 15
  rollouts: 2
  rollout_policy: candidate
search:
  num_actions: 128
  rollout_steps: 4
train:
  learner: residual
  weigh_by: spread
  target_scale: 4
run:
  logdir: runs/ant_zoo_dagger
