# Whole POLISH runs per variant and seed (polish-dist ablation runs), evaluated every iteration
# on the same 50 episodes. All but "paper" search with a sample std floor of 0.3.
base: [algo.rollouts=2, algo.iterations=10, eval.episodes=50, train.entropy_coef=0.0]
variants:
  paper:           [search.q_normalization=tree, train.target=visits, train.target_form=fit, train.target_clip=false, train.entropy_coef=1.0]
  q_kl10:          [search.sample_std=0.3, train.target=q, train.kl_coef=10.0, train.target_std=policy]
  q_kl10_better:   [search.sample_std=0.3, train.target=q, train.kl_coef=10.0, train.target_std=policy, train.segment_filter=better]
  taken_kl10_better: [search.sample_std=0.3, train.target=taken, train.kl_coef=10.0, train.target_std=policy, train.segment_filter=better]
