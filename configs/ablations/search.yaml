# The search's settings, compared on the same start states (polish-dist ablation search).
# Each variant lists config overrides on top of the base config; "paper" is the authors' search
# as our first version ran it (Q bounds over the whole tree, the policy's own std).
variants:
  paper:              [search.q_normalization=tree]
  node_bounds:        [search.q_normalization=node]
  tree_std0.3:        [search.q_normalization=tree, search.sample_std=0.3]
  step_std0.3:        [search.q_normalization=step, search.sample_std=0.3]
  node_std0.3:        [search.q_normalization=node, search.sample_std=0.3]
  node_std0.5:        [search.q_normalization=node, search.sample_std=0.5]
  node_std0.3_mean:   [search.q_normalization=node, search.sample_std=0.3, search.backup=mean]
  node_std0.3_noise0: [search.q_normalization=node, search.sample_std=0.3, search.dirichlet_weight=0.0]
  node_std0.3_act_q:  [search.q_normalization=node, search.sample_std=0.3, search.acting=q]
