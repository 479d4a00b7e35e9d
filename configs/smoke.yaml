# A small POLISH run for the README's first command and CI: about a minute on 2 cores.
# Hopper-v5 from the committed weak PPO policy (policies/Hopper-v5-150k: 74 PPO iterations,
# 1660 on whole episodes) with a 200-step horizon, the default guarded rollout expert with
# shorter rollouts, a local Ray instance. Measured (docs/results.md, "The first command"):
# the evaluation goes 472 -> 576 in 5 iterations, every update kept; the noise control
# (targets of random noise the size of the search's shift, no search) gets 472 -> 485.
extends: hopper.yaml
env:
  max_episode_steps: 200
policy:
  init: policies/Hopper-v5-150k/ppo.zip
algo:
  iterations: 5
  segment_length: 20
  rollouts: 4
search:
  num_actions: 8
  rollout_steps: 16
train:
  epochs: 4
  batch_size: 256
eval:
  episodes: 5
run:
  workers: 2
  logdir: runs/smoke
