"""The search's rollout leaves: K mean-action rollouts in lockstep equal the same rollouts run one
by one through env.step, bit for bit; what they add to the search; and the guard."""

import numpy as np
import pytest

from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.algorithm.expert import expert_episode, mean_action_episode
from polish_dist.algorithm.policy import Policy
from polish_dist.algorithm.search.leaf_rollouts import leaf_values, plain_leaf_values
from polish_dist.algorithm.search.settings import SearchConfig
from polish_dist.algorithm.segments import run_segment

ENVS = [("Hopper-v5", {}), ("Walker2d-v5", {}), ("Ant-v5", {}), ("HalfCheetah-v5", {}),
        ("Swimmer-v5", {})]  # Swimmer: the generic (gymnasium) step path


def fresh_policy(env, seed=0):
    import torch

    torch.manual_seed(seed)
    return Policy.create(env.observation_space, env.action_space, env.env_id).numpy()


def children_of(env, policy, seed, warmup=20, k=8):
    rng = np.random.default_rng(seed)
    obs = env.reset(seed=seed)
    for _ in range(warmup):
        obs = env.step(policy.mean(obs) + 0.3 * rng.standard_normal(env.act_dim)).obs
    parent = env.snapshot()
    actions = policy.mean(obs) + 0.5 * rng.standard_normal((k, env.act_dim))
    return env.expand(parent, actions)


@pytest.mark.parametrize("env_id,kwargs", ENVS)
@pytest.mark.parametrize("native", [True, False])
def test_lockstep_rollouts_equal_the_plain_loop_bit_for_bit(env_id, kwargs, native):
    env = SnapshotEnv(env_id, kwargs, max_episode_steps=40)
    if not native:
        env._stepper = None  # the Python loop over the states
    policy = fresh_policy(env)
    children = children_of(env, policy, seed=3, warmup=5)
    assert not children.terminated.all()
    before = (children.obs.copy(), children.physics.copy())
    for h in (0, 1, 25, 40):  # 40: past the time limit (5 + 1 + 40 > 40)
        fast, fast_steps = leaf_values(env, policy, children, h, 0.99)
        slow, slow_steps = plain_leaf_values(env, policy, children, h, 0.99)
        np.testing.assert_array_equal(fast, slow)
        assert fast_steps == slow_steps
    assert fast_steps > 0
    np.testing.assert_array_equal(children.obs, before[0])  # the tree's children untouched
    np.testing.assert_array_equal(children.physics, before[1])
    if env_id in ("HalfCheetah-v5", "Swimmer-v5"):  # never terminate: every rollout cut at T
        assert fast_steps == 8 * (40 - 6)


def test_a_rollout_that_falls_is_worth_its_rewards_until_the_fall():
    env = SnapshotEnv("Hopper-v5")
    policy = fresh_policy(env)  # a fresh policy falls within a few dozen steps
    children = children_of(env, policy, seed=1, warmup=5)
    values, steps = leaf_values(env, policy, children, 200, 1.0)
    assert steps < 8 * 200  # some rollouts stopped at a fall
    # With discount 1 and a fall, the value is exactly the rollout's raw rewards (no V tail).
    for i in range(len(children)):
        obs = env.restore(children.snapshot(i))
        total, fell = 0.0, False
        for _ in range(200):
            r = env.step(policy.mean_rows(obs[None])[0])
            total += r.reward
            obs = r.obs
            if r.terminated:
                fell = True
                break
        if fell:
            assert values[i] == pytest.approx(total, rel=1e-12)
    assert any(values < 200)


def test_rollout_steps_zero_is_the_authors_search():
    env = SnapshotEnv("Hopper-v5")
    policy = fresh_policy(env)
    env.reset(seed=0)
    start = env.snapshot()
    a = run_segment(start, policy, 5, SearchConfig(num_actions=6, simulations=3), 7, env=env)
    b = run_segment(start, policy, 5, SearchConfig(num_actions=6, simulations=3,
                                                   rollout_steps=0), 7, env=env)
    np.testing.assert_array_equal(a.taken, b.taken)
    c = run_segment(start, policy, 5, SearchConfig(num_actions=6, simulations=3,
                                                   rollout_steps=10), 7, env=env)
    assert c.env_steps > a.env_steps  # the rollouts are counted as simulator steps


@pytest.fixture(scope="module")
def committed_hopper():
    return Policy.load_sb3("policies/Hopper-v5/ppo.zip").numpy()


def test_the_rollout_expert_takes_the_best_valued_of_its_k_children(committed_hopper):
    env = SnapshotEnv("Hopper-v5")
    env.reset(seed=5)
    start = env.snapshot()
    s = SearchConfig(num_actions=8, simulations=0, rollout_steps=16, dirichlet_weight=0.0)
    seg = run_segment(start, committed_hopper, 3, s, 11, env=env)
    for step in range(3):
        assert seg.q[step][seg.taken_index[step]] == seg.q[step].max()
        assert (seg.visits[step] == 0).all()
    # K children, each rolled out 16 steps, per step taken
    assert seg.env_steps == 3 * 8 * 17


def test_the_guard_replaces_a_worse_segment_by_the_mean_action(committed_hopper):
    # A search that acts at random (uniform prior, no simulations, V-free values all equal...)
    # is worse than the committed policy's mean action somewhere; with the guard the episode
    # is never below the mean action's own from the same reset (the rollout algorithm's
    # improvement property, exact on the simulator).
    env = SnapshotEnv("Hopper-v5", max_episode_steps=300)
    noisy = SearchConfig(num_actions=4, simulations=0, sample_std=0.6, include_policy_action=False,
                         dirichlet_weight=0.0)
    guarded = SearchConfig(num_actions=4, simulations=0, sample_std=0.6,
                           include_policy_action=False, dirichlet_weight=0.0,
                           guard="return_to_go")
    for seed in (3000000, 3000001):
        base = mean_action_episode(env, committed_hopper, seed)
        free = expert_episode(env, committed_hopper, noisy, 25, seed)
        safe = expert_episode(env, committed_hopper, guarded, 25, seed)
        assert free.rejected == 0
        assert safe.episode_return >= base.episode_return - 1e-9
        assert safe.rejected > 0  # it had to step in
        assert not safe.fell or base.fell


def test_a_segment_the_guard_rejects_is_trained_toward_the_policy_itself(committed_hopper):
    from polish_dist.algorithm.learning.dataset import Dataset
    from polish_dist.algorithm.learning.targets import TargetSpec

    env = SnapshotEnv("Hopper-v5", max_episode_steps=200)
    guarded = SearchConfig(num_actions=4, simulations=0, sample_std=0.6,
                           include_policy_action=False, dirichlet_weight=0.0,
                           guard="return_to_go")
    segments = []
    for seed in range(3000000, 3000006):
        env.reset(seed=seed)
        seg = run_segment(env.snapshot(), committed_hopper, 10, guarded, seed, env=env)
        assert seg.accepted == (seg.return_to_go >= seg.policy_return_to_go)
        # the two mean-action rollouts to T (from the start, and from where the search ended)
        assert seg.guard_env_steps <= 2 * 200 - len(seg)
        assert seg.guard_env_steps >= 1
        segments.append(seg)
    assert any(not s.accepted for s in segments)
    data = Dataset.from_segments(segments, 0.99, 0.95, target=TargetSpec(), low=-1.0, high=1.0)
    row = 0
    for seg in segments:
        rows = slice(row, row + len(seg))
        moved = np.abs(data.target_mean[rows] - data.search_mean[rows]).max()
        if seg.accepted:
            assert moved > 0  # the search's evidence moves the policy
        else:
            assert moved == 0  # exactly the policy: no gradient
        row += len(seg)
