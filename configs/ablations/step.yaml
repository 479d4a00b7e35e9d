# One learning step on the same search data (polish-dist ablation step): the target and the
# learning step. "control" gives every searched action the same weight (no evidence), so its
# target is the policy itself: it must leave the policy, and its evaluation, unchanged.
base: [train.entropy_coef=0.0]
variants:
  control:            [train.target=q, train.target_temperature=1.0e9]
  paper:              [train.target=visits, train.target_form=fit, train.target_clip=false, train.entropy_coef=1.0]
  visits_fit_clip:    [train.target=visits, train.target_form=fit]
  visits_shift:       [train.target=visits, train.target_form=shift]
  q_shift:            [train.target=q]
  q_shift_t0.5:       [train.target=q, train.target_temperature=0.5]
  q_shift_t2:         [train.target=q, train.target_temperature=2.0]
  q_shift_kl1:        [train.target=q, train.kl_coef=1.0]
  q_shift_kl10:       [train.target=q, train.kl_coef=10.0]
  q_shift_kl100:      [train.target=q, train.kl_coef=100.0]
  q_shift_stdpolicy:  [train.target=q, train.target_std=policy]
  q_shift_vboth:      [train.target=q, train.value_data=both]
  q_shift_lr1e-4:     [train.target=q, train.learning_rate=1.0e-4]
