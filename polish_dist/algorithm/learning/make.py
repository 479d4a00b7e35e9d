"""Which learner a run's config asks for (``train.learner``), built around the run's policy or
put back from a checkpoint's files."""

from __future__ import annotations

from pathlib import Path

from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.algorithm.learning.learner import Learner, run_policy
from polish_dist.algorithm.learning.residual_learner import BASE_FILE, ResidualLearner
from polish_dist.algorithm.policy import Policy, vecnormalize_path


def learner_for(config, policy):
    """The learner ``config.train.learner`` names, holding ``policy`` (the residual learner:
    around it, frozen)."""
    c = config
    if c.train.learner == "residual":
        return ResidualLearner(policy, c.train, c.search.discount, c.run.seed)
    return Learner(policy, c.train, c.search.discount, c.algo.aggregate, c.run.seed)


def make_learner(config, env: SnapshotEnv, files: dict[str, bytes] | None = None):
    """The learner ``config.train.learner`` names, holding the run's policy: a checkpoint's
    state (``files``) put back when resuming. The residual learner is built around the frozen
    initial policy (a checkpoint keeps its own copy, so a resumed run needs no policy.init)."""
    c = config
    if c.train.learner == "residual":
        if files is not None and BASE_FILE in files:
            policy = Policy.from_bytes(files[BASE_FILE],
                                       files.get(vecnormalize_path(Path(BASE_FILE)).name))
            policy.check_fits(env.obs_dim, env.act_dim, env.env_id)
        else:
            policy = run_policy(c.policy, env, c.run.seed)
    else:
        policy = run_policy(c.policy, env, c.run.seed, files)
    learner = learner_for(c, policy)
    if files is not None:
        learner.restore(files)
    return learner
