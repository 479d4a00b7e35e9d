"""The batched expansion path must return exactly what gymnasium's own env.step returns."""

import numpy as np
import pytest

from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv


# A narrower healthy range for Ant, so random actions reach terminal children too.
CASES = [("Hopper-v5", {}), ("Walker2d-v5", {}), ("Ant-v5", {"healthy_z_range": (0.5, 1.0)}),
         ("HalfCheetah-v5", {}), ("InvertedPendulum-v5", {})]


@pytest.mark.parametrize("env_id,kwargs", CASES)
def test_fast_expansion_equals_gymnasium_step(env_id, kwargs):
    fast = SnapshotEnv(env_id, kwargs)
    generic = SnapshotEnv(env_id, kwargs, fast_path=False)
    assert fast.fast_model is not None and generic.fast_model is None
    rng = np.random.default_rng(0)
    fast.reset(seed=3)
    checked = terminated_seen = 0
    for step in range(60):  # expand at every state along a random trajectory
        parent = fast.snapshot()
        # Actions beyond the bounds too: both paths must clip the same way.
        actions = rng.normal(0, 2.0, size=(16, fast.act_dim))
        a = fast.expand(parent, actions)
        b = generic.expand(parent, actions)
        np.testing.assert_array_equal(a.obs, b.obs)
        np.testing.assert_array_equal(a.rewards, b.rewards)
        np.testing.assert_array_equal(a.terminated, b.terminated)
        np.testing.assert_array_equal(a.truncated, b.truncated)
        np.testing.assert_array_equal(a.physics, b.physics)
        np.testing.assert_array_equal(a.derived, b.derived)
        terminated_seen += int(a.terminated.any())
        checked += 1
        fast.restore(parent)
        r = fast.step(rng.uniform(-1, 1, fast.act_dim))
        if r.terminated:
            fast.reset(seed=100 + step)
    assert checked == 60
    if env_id != "HalfCheetah-v5":  # the only one of these that never terminates
        assert terminated_seen > 0, "termination logic was not exercised"


def test_expanded_child_restores_and_steps_like_the_original():
    """A child state produced by the batched path is a valid snapshot for gymnasium's step."""
    env = SnapshotEnv("Ant-v5")
    env.reset(seed=0)
    parent = env.snapshot()
    actions = np.random.default_rng(0).uniform(-1, 1, size=(4, env.act_dim))
    children = env.expand(parent, actions)
    nxt = np.full(env.act_dim, 0.3)
    env.restore(children.snapshot(2))
    via_child = env.step(nxt)
    env.restore(parent)
    env.step(actions[2])
    direct = env.step(nxt)
    np.testing.assert_array_equal(via_child.obs, direct.obs)
    assert via_child.reward == direct.reward
