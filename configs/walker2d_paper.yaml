# The authors' search and loss exactly (google-research polish/): a tree of K = 32 sampled
# actions per node, 8 simulations per step, children valued by V, Q normalised by the whole
# tree's bounds, the visit-count Gaussian fitted to the K searched actions, KL + H, every
# update kept.
extends: walker2d.yaml
validation:
  episodes: 0                 # every update kept
search:
  num_actions: 32             # K sampled actions per node
  simulations: 8              # per step taken
  rollout_steps: 0            # children valued by V alone
  guard: none                 # every segment's search kept
  c_puct: 2.0
  dirichlet_alpha: 1.75
  dirichlet_weight: 0.5
  backup: max
  q_normalization: tree
train:
  target: visits
  target_form: fit
  target_clip: false
  entropy_coef: 1.0
run:
  logdir: runs/walker2d_paper
