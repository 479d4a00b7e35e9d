env:
  id: Ant-v5
  kwargs: {}
  max_episode_steps: 1000
  emulate_step_s: null
policy:
  init: policies/Ant-v5-zoo/ppo.zip
  vecnormalize: null
  net_arch:
  - 64
  - 64
  activation: tanh
search:
  num_actions: 128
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
  sample_std: 0.0
  rollout_steps: 4
  guard: none
  refinements: 0
  refine_temperature: 1.0
  smooth_samples: 0
  smooth_scale: 0.001
algo:
  iterations: 15
  segment_length: 4
  rollouts: 2
  aggregate: false
  rollout_policy: candidate
validation:
  mode: paired
  episodes: 20
  z: 1.0
  seed: 2000000
  confirm_episodes: 0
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
  segment_filter: all
  kl_coef: 0.0
  anchor_coef: 0.0
  value_data: search
  ppo_coef: 0.0
  target_noise: 0.0
  target_scale: -4.0
  on_nonfinite: stop
  learner: residual
  residual_members: 5
  residual_epochs: 200
  weigh_by: spread
eval:
  episodes: 30
  every: 1
  seed: 1000000
run:
  workers: 1
  rollout_workers: 1
  seed: 2
  logdir: docs/results/figure2_k128_residual_candidate_noguard_zoo/Ant-v5/polish_t4_flip/seed_2
  address: null
  num_cpus: 1
  keep_checkpoints: 3
scheduling:
  segment_batch: null
  pipeline: true
  stream_interval_s: 0.005
fault_tolerance:
  segment_timeout_s: 900.0
  call_timeout_s: 900.0
  max_retries: 3
