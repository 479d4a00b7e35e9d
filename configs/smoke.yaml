# A small POLISH run for the README's first command and CI: about a minute on 2 cores.
# Hopper-v5 from the committed PPO policy (policies/Hopper-v5/ppo.zip, inherited from
# hopper.yaml) with a 100-step horizon, the default guarded rollout expert with shorter
# rollouts, a local Ray instance.
extends: hopper.yaml
env:
  max_episode_steps: 100
algo:
  iterations: 5
  segment_length: 20
  rollouts: 8
search:
  num_actions: 8
  rollout_steps: 16
train:
  epochs: 4
  batch_size: 256
eval:
  episodes: 3
run:
  workers: 2
  logdir: runs/smoke
