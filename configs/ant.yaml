# POLISH on Ant-v5: the paper's scale (T = 1000, t = 32, K = 32 sampled actions, 8 simulations
# per step, c = 2.0, Dirichlet 1.75 / 0.5, discount 0.99, Adam 3e-4, batch 1024) with the
# search and learning step chosen by measurement (docs/results.md): Q normalised per node, a
# Q-weighted target applied as a shift of the policy, updates kept only when validated.
# ant_paper.yaml is the authors' search and loss exactly.
# Make an initial policy first (1000 PPO iterations, as the paper does):
#   polish-dist pretrain --env Ant-v5 --out policies/Ant-v5 --iterations 1000 --seed 0
#   polish-dist run --config configs/ant.yaml --workers 32
env:
  id: Ant-v5
  max_episode_steps: 1000     # T
policy:
  init: null
  net_arch: [64, 64]          # separate 2x64 tanh MLPs for the actor and the value function
  activation: tanh
algo:
  iterations: 100
  segment_length: 32          # t
  rollouts: 4                 # trajectories of the current policy per iteration
  aggregate: false
  validation_episodes: 20     # keep an update only if these episodes don't get worse
search:
  num_actions: 32             # K sampled actions per node
  simulations: 8              # per step taken
  c_puct: 2.0
  dirichlet_alpha: 1.75
  dirichlet_weight: 0.5
  discount: 0.99
  backup: max
  q_normalization: node       # the authors' (MuZero's) tree-wide bounds: tree
  include_policy_action: true
train:
  target: q                   # softmax(A / std A) over the K searched actions; paper: visits
  target_form: shift          # the policy moved by what the weights prefer; paper: fit
  target_clip: true           # actions as the env receives them
  entropy_coef: 0.0           # the paper's KL(pi || pi_MCTS) + H(pi): 1.0
  learning_rate: 3.0e-4
  adam_eps: 1.0e-5
  batch_size: 1024
  epochs: 10
  max_grad_norm: 0.5
  value_coef: 0.5
  value_clip: 0.2
  gae_lambda: 0.95
eval:
  episodes: 30
  every: 1
run:
  workers: 32
  logdir: runs/ant
