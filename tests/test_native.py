"""The search's C kernel must give exactly what its Python loops give, and be built where it can."""

import dataclasses
import shutil
import sysconfig

import numpy as np
import pytest

from polish_dist.algorithm import native
from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.algorithm.policy import Policy
from polish_dist.algorithm.search import mcts
from polish_dist.algorithm.search.native_tree import NativeMCTS
from polish_dist.algorithm.search.settings import SearchConfig
from polish_dist.algorithm.segments import SegmentResult, run_segment

ENVS = [("Hopper-v5", {}), ("Walker2d-v5", {}), ("Ant-v5", {"healthy_z_range": (0.5, 1.0)}),
        ("HalfCheetah-v5", {}), ("InvertedPendulum-v5", {})]
TIMINGS = {"seconds", "search_seconds", "search_cpu_seconds"}


def test_the_kernel_is_built_where_a_compiler_is():
    # The extension is optional so installs without a compiler still work; where one exists a
    # failed build would silently leave the search on its Python loops, so it fails here.
    if shutil.which(sysconfig.get_config_var("CC").split()[0] or "cc") is None:
        pytest.skip("no C compiler: the search runs its Python loops")
    assert native.kernel() is not None, "polish_dist/algorithm/_native.c was not built"
    assert native.enabled()


needs_kernel = pytest.mark.skipif(not native.enabled(), reason="the C kernel is not built")


def python_env(env_id, kwargs=None):
    env = SnapshotEnv(env_id, kwargs)
    env._stepper = None  # the Python loop over the children
    return env


@needs_kernel
@pytest.mark.parametrize("env_id,kwargs", ENVS)
def test_children_stepped_in_c_equal_the_python_loop(env_id, kwargs):
    fast, slow = SnapshotEnv(env_id, kwargs), python_env(env_id, kwargs)
    assert fast.native and not slow.native
    rng = np.random.default_rng(0)
    fast.reset(seed=3)
    for step in range(30):
        parent = fast.snapshot()
        actions = rng.normal(0, 2.0, size=(16, fast.act_dim))  # beyond the bounds too
        a, b = fast.expand(parent, actions), slow.expand(parent, actions)
        for f in ("obs", "rewards", "terminated", "truncated", "physics", "derived"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
        # and from a child (its own solver warm start), read-only as Ray hands snapshots over
        child = a.snapshot(3)
        child.physics.setflags(write=False)
        c, d = fast.expand(child, actions), slow.expand(child, actions)
        np.testing.assert_array_equal(c.physics, d.physics)
        np.testing.assert_array_equal(c.obs, d.obs)
        fast.restore(parent)
        if fast.step(rng.uniform(-1, 1, fast.act_dim)).terminated:
            fast.reset(seed=100 + step)


@needs_kernel
def test_the_kernel_refuses_arrays_of_the_wrong_size():
    env = SnapshotEnv("Hopper-v5")
    env.reset(seed=0)
    snap = env.snapshot()
    out = np.empty((2, env.n_physics)), np.empty((2, env.n_derived))
    with pytest.raises(ValueError, match="parent_physics"):
        native.kernel().step_children(env._stepper, snap.physics[:-1], np.zeros((2, 3)), *out,
                                      None, False)
    with pytest.raises(ValueError, match="actions"):  # Hopper has 3 actuators
        native.kernel().step_children(env._stepper, snap.physics, np.zeros((2, 4)), *out,
                                      None, False)
    with pytest.raises(ValueError, match="out_physics"):
        native.kernel().step_children(env._stepper, snap.physics, np.zeros((3, 3)), *out,
                                      None, False)


def segments(env_id, settings, use_kernel, monkeypatch, seed=0, t=24, policy=None):
    """Two segments of a fresh policy, searched with the kernel or with POLISH_DIST_NATIVE=0."""
    monkeypatch.setenv("POLISH_DIST_NATIVE", "1" if use_kernel else "0")
    env = SnapshotEnv(env_id)
    assert env.native == use_kernel
    policy = Policy.load_sb3(policy) if policy else Policy.create(
        env.observation_space, env.action_space, env_id, seed=0)
    out = []
    for i in range(2):
        env.reset(seed=seed + i)
        for _ in range(10 * i):
            env.step(np.zeros(env.act_dim))
        out.append(run_segment(env.snapshot(), policy.numpy(), t, settings, seed=seed + i,
                               env=env))
    monkeypatch.delenv("POLISH_DIST_NATIVE")
    return out


def assert_same_segments(a, b):
    fields = [f.name for f in dataclasses.fields(SegmentResult) if f.name not in TIMINGS]
    for x, y in zip(a, b, strict=True):
        for f in fields:
            np.testing.assert_array_equal(np.asarray(getattr(x, f)), np.asarray(getattr(y, f)),
                                          err_msg=f)


SETTINGS = [
    ("Hopper-v5", SearchConfig()),
    ("Hopper-v5", "policies/Hopper-v5/ppo.zip"),  # normalised observations, scaled rewards
    ("Hopper-v5", SearchConfig(q_normalization="tree", backup="mean")),
    ("Hopper-v5", SearchConfig(q_normalization="step", acting="q", num_actions=7,
                               simulations=20, include_policy_action=False, antithetic=False)),
    ("Walker2d-v5", SearchConfig(sample_std=0.3, dirichlet_weight=0.0)),
    ("Ant-v5", SearchConfig(num_actions=8, simulations=4)),
    ("Hopper-v5", SearchConfig(num_actions=8, simulations=0, rollout_steps=3, refinements=2)),
    ("Hopper-v5", SearchConfig(num_actions=6, simulations=4, rollout_steps=2, smooth_samples=1)),
]


@needs_kernel
@pytest.mark.parametrize("env_id,settings", SETTINGS)
def test_the_tree_walked_in_c_gives_the_same_segments(env_id, settings, monkeypatch):
    policy = None
    if isinstance(settings, str):
        policy, settings = settings, SearchConfig()
    a = segments(env_id, settings, True, monkeypatch, policy=policy)
    b = segments(env_id, settings, False, monkeypatch, policy=policy)
    assert_same_segments(a, b)
    assert all(len(s) > 1 for s in a)


@needs_kernel
def test_tree_growth_and_release_change_nothing(monkeypatch):
    # From 4 nodes the arrays are reallocated several times, and with a low threshold the
    # Python objects of the nodes left behind are released at most steps.
    made = []
    monkeypatch.setattr(mcts, "RELEASE_AFTER", 8)
    original = NativeMCTS.__init__

    def small(self, env, policy, settings, rng, capacity=256):
        original(self, env, policy, settings, rng, capacity=4)
        made.append(self)

    monkeypatch.setattr(NativeMCTS, "__init__", small)
    a = segments("Hopper-v5", SearchConfig(), True, monkeypatch, t=40)
    assert made and all(m.capacity >= 256 for m in made)
    assert all(len(m.children) < int(m.counts[0]) for m in made)  # some were released
    assert_same_segments(a, segments("Hopper-v5", SearchConfig(), False, monkeypatch, t=40))
