# The tree search that was the default before the rollout expert (docs/results.md measures the
# two): K = 32 sampled actions per node, 8 simulations per step, children valued by V, Q
# normalised per node; the same learning step as hopper.yaml. The Figure 2 and ablation runs in
# docs/results.md that predate the rollout expert ran with these settings.
extends: hopper.yaml
validation:                   # the validation those runs had
  mode: ratchet
  episodes: 20
search:
  num_actions: 32
  simulations: 8
  rollout_steps: 0
  guard: none
  c_puct: 2.0
  dirichlet_alpha: 1.75
  dirichlet_weight: 0.5
  backup: max
  q_normalization: node
run:
  logdir: runs/hopper_tree
