"""Studies of the system: the paper's figures, ablations, benchmarks and the PPO baseline.
Each drives the algorithm (``polish_dist.algorithm``) or the distributed run
(``polish_dist.distributed``); none is needed to train."""
