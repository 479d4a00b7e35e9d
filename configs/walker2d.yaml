# POLISH on Walker2d-v5: the paper's scale (T = 1000, t = 32, discount 0.99, Adam 3e-4, batch 1024)
# with the expert and the learning step chosen by measurement (docs/results.md): each of
# K = 8 candidate actions (the policy's mean and 7 draws from it) valued by 64 steps of the
# policy's mean action on the simulator plus V (the rollout algorithm), a segment's search
# kept only where its return-to-go is at least the mean action's, a Q-weighted target
# applied as a shift of the policy, updates kept only when validated.
# walker2d_paper.yaml is the authors' search and loss exactly.
# The initial policy policies/Walker2d-v5/ppo.zip was made as the paper makes its own (policies/README.md):
#   polish-dist pretrain --env Walker2d-v5 --out policies/Walker2d-v5 --iterations 1000 --seed 0
#   polish-dist run --config configs/walker2d.yaml --workers 32
env:
  id: Walker2d-v5
  max_episode_steps: 1000     # T
policy:
  init: policies/Walker2d-v5/ppo.zip
  net_arch: [64, 64]          # separate 2x64 tanh MLPs for the actor and the value function
  activation: tanh
algo:
  iterations: 100
  segment_length: 32          # t
  rollouts: 4                 # trajectories of the current policy per iteration
  aggregate: false
  rollout_policy: incumbent   # whose rollouts give the start states; candidate (residual
                              # learner): the last trained weights, even if validation undid them
validation:                   # an iteration's update is kept only if it validates
  mode: paired                # each iteration a fresh draw, run by the new policy and the old
  episodes: 20                # per policy (40 real episodes)
  z: 1.0                      # kept if their mean difference is >= 1 standard error
search:
  num_actions: 8              # K candidate actions per step (the authors' tree: 32)
  simulations: 0              # 0: the best-valued of the K is taken (the authors' tree: 8)
  rollout_steps: 64           # h: each candidate valued by h mean-action steps + V (authors: 0)
  guard: return_to_go         # keep a segment's search only where it does no worse (authors: none)
  dirichlet_weight: 0.0       # root noise steers simulations; with none it has no effect
  discount: 0.99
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
  logdir: runs/walker2d
