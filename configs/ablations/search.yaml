# The search's settings, compared on the same start states (polish-dist ablation search).
# Each variant lists config overrides on top of the base config; "paper" is the authors' search
# as our first version ran it (Q bounds over the whole tree).
variants:
  paper:            [search.q_normalization=tree]
  step_bounds:      [search.q_normalization=step]
  node_bounds:      [search.q_normalization=node]
  node_mean_backup: [search.q_normalization=node, search.backup=mean]
  node_no_noise:    [search.q_normalization=node, search.dirichlet_weight=0.0]
  node_noise_0.25:  [search.q_normalization=node, search.dirichlet_alpha=0.6, search.dirichlet_weight=0.25]
  node_act_q:       [search.q_normalization=node, search.acting=q]
