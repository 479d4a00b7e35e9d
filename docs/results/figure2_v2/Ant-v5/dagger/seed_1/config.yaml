env:
  id: Ant-v5
  kwargs: {}
  max_episode_steps: 1000
policy:
  init: policies/Ant-v5/ppo.zip
  vecnormalize: null
  net_arch:
  - 64
  - 64
  activation: tanh
  log_std_init: 0.0
search:
  num_actions: 8
  simulations: 0
  c_puct: 2.0
  dirichlet_alpha: 1.75
  dirichlet_weight: 0.0
  discount: 0.99
  backup: max
  q_normalization: node
  acting: visits
  include_policy_action: true
  antithetic: true
  min_target_std: 0.001
  sample_std: 0.0
  rollout_steps: 64
  guard: none
algo:
  iterations: 15
  segment_length: 1
  rollouts: 2
  aggregate: true
  aggregate_window: null
  validation: paired
  validation_episodes: 20
  validation_z: 1.0
  validation_seed: 2000000
train:
  learning_rate: 0.0003
  adam_eps: 1.0e-05
  batch_size: 1024
  epochs: 10
  max_grad_norm: 0.5
  entropy_coef: 0.0
  value_coef: 0.5
  value_clip: 0.2
  gae_lambda: 0.95
  target: q
  target_form: shift
  target_temperature: 1.0
  target_clip: true
  target_std: fit
  min_target_std: 0.001
  segment_filter: all
  kl_coef: 0.0
  lr_schedule: constant
  value_data: search
  ppo_coef: 0.0
  ppo_clip: 0.2
  target_noise: 0.0
  on_nonfinite: stop
eval:
  episodes: 30
  every: 1
  deterministic: true
  seed: 1000000
run:
  workers: 1
  rollout_workers: 1
  seed: 1
  logdir: docs/results/figure2_v2/Ant-v5/dagger/seed_1
  address: null
  num_cpus: 1
  max_in_flight: null
  segment_batch: null
  pipeline: true
  stream_interval_s: 0.005
  segment_timeout_s: 900.0
  call_timeout_s: 900.0
  max_retries: 3
  emulate_step_s: null
  keep_checkpoints: 3
