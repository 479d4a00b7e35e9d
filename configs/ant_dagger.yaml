# DAgger: one-step expert feedback at every state (t = 1), datasets aggregated over iterations.
extends: ant.yaml
algo:
  segment_length: 1
  aggregate: true
search:
  guard: none                 # at t = 1 the search already compares its action with the mean
                              # action's; the guard would repeat it to T (2 (T - s) steps a state)
run:
  logdir: runs/ant_dagger
