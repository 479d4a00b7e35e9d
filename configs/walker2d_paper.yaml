# The authors' search and loss exactly (google-research polish/): Q normalised by the whole
# tree's bounds, the visit-count Gaussian fitted to the K searched actions, KL + H, every
# update kept.
extends: walker2d.yaml
algo:
  validation_episodes: 0
search:
  q_normalization: tree
train:
  target: visits
  target_form: fit
  target_clip: false
  entropy_coef: 1.0
run:
  logdir: runs/walker2d_paper
