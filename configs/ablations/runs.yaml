# Whole POLISH runs per variant and seed (polish-dist ablation runs), evaluated every iteration
# on the same 50 episodes. "paper" is the authors' search and loss as our first version ran
# them; each other variant changes what its name says.
base: [validation.episodes=0, algo.rollouts=2, algo.iterations=10, eval.episodes=50, train.entropy_coef=0.0]
variants:
  paper:               [search.q_normalization=tree, train.target=visits, train.target_form=fit, train.target_clip=false, train.entropy_coef=1.0]
  paper_node:          [search.q_normalization=node, train.target=visits, train.target_form=fit, train.target_clip=false, train.entropy_coef=1.0]
  visits_shift_node:   [search.q_normalization=node, train.target=visits, train.target_form=shift]
  q_shift_node:        [search.q_normalization=node, train.target=q, train.target_form=shift]
  q_shift_node_kl1:    [search.q_normalization=node, train.target=q, train.target_form=shift, train.kl_coef=1.0]
  paper_vboth:         [search.q_normalization=tree, train.target=visits, train.target_form=fit, train.target_clip=false, train.entropy_coef=1.0, train.value_data=both]
  std0.3_q_kl10:       [search.sample_std=0.3, train.target=q, train.kl_coef=10.0, train.target_std=policy]
  paper_node_better:   [search.q_normalization=node, train.target=visits, train.target_form=fit, train.target_clip=false, train.entropy_coef=1.0, train.segment_filter=better]
  paper_node_vboth:    [search.q_normalization=node, train.target=visits, train.target_form=fit, train.target_clip=false, train.entropy_coef=1.0, train.value_data=both]
  paper_node_better_vboth: [search.q_normalization=node, train.target=visits, train.target_form=fit, train.target_clip=false, train.entropy_coef=1.0, train.segment_filter=better, train.value_data=both]
  visits_shift_node_better_vboth: [search.q_normalization=node, train.target=visits, train.target_form=shift, train.segment_filter=better, train.value_data=both]
  q_shift_node_better_vboth: [search.q_normalization=node, train.target=q, train.target_form=shift, train.segment_filter=better, train.value_data=both]
  paper_node_validated:  [search.q_normalization=node, train.target=visits, train.target_form=fit, train.target_clip=false, train.entropy_coef=1.0, validation.mode=ratchet, validation.episodes=20]
  q_shift_node_validated: [search.q_normalization=node, train.target=q, train.target_form=shift, validation.mode=ratchet, validation.episodes=20]
  paper_validated:       [search.q_normalization=tree, train.target=visits, train.target_form=fit, train.target_clip=false, train.entropy_coef=1.0, validation.mode=ratchet, validation.episodes=20]
