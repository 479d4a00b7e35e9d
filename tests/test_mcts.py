import numpy as np
import pytest

from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.errors import ConfigError
from polish_dist.algorithm.policy import Policy
from polish_dist.algorithm.search.mcts import MCTS
from polish_dist.algorithm.search.settings import SearchConfig
from polish_dist.algorithm.learning.targets import visit_target
from polish_dist.algorithm.segments import gaussian_kl, run_segment


@pytest.fixture(scope="module")
def hopper():
    env = SnapshotEnv("Hopper-v5")
    policy = Policy.create(env.observation_space, env.action_space, "Hopper-v5", seed=0)
    env.reset(seed=0)
    return env, policy, env.snapshot()


def test_segment_has_all_fields_with_consistent_shapes(hopper):
    env, policy, start = hopper
    s = SearchConfig(num_actions=8, simulations=4)
    res = run_segment(start, policy, 6, s, seed=0, env=env)
    n = len(res)
    assert 1 <= n <= 6
    assert res.obs.shape == (n, 11) and res.actions.shape == (n, 8, 3)
    assert res.visits.shape == (n, 8) and res.target_mean.shape == (n, 3)
    assert res.target_std.shape == (n, 3) and res.root_value.shape == (n,)
    assert res.rewards.shape == (n,) and res.taken.shape == (n, 3)
    np.testing.assert_array_equal(res.obs[0], start.obs)
    # each step runs `simulations` new simulations; reused visits come along from the subtree
    assert (res.visits.sum(axis=1) >= s.simulations).all()
    assert res.search_return == pytest.approx(res.rewards.sum())
    assert res.env_steps > 0 and res.kl >= 0


def test_same_inputs_and_seed_give_the_same_segment(hopper):
    env, policy, start = hopper
    a = run_segment(start, policy, 8, SearchConfig(), seed=5, env=env)
    b = run_segment(start, policy, 8, SearchConfig(), seed=5, env=SnapshotEnv("Hopper-v5"))
    c = run_segment(start, policy, 8, SearchConfig(), seed=6, env=env)
    for field in ("obs", "actions", "visits", "target_mean", "target_std", "rewards"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert a.search_return == b.search_return and a.kl == b.kl
    assert not np.array_equal(a.actions, c.actions)


def test_root_includes_the_policys_own_action(hopper):
    env, policy, start = hopper
    res = run_segment(start, policy, 3, SearchConfig(num_actions=4), seed=0, env=env)
    fast = policy.numpy()
    for i in range(len(res)):
        np.testing.assert_allclose(res.actions[i, 0], fast.mean(res.obs[i]), atol=1e-12)


def test_expert_acts_with_the_most_visited_action(hopper):
    env, policy, start = hopper
    res = run_segment(start, policy, 5, SearchConfig(num_actions=6, simulations=12), seed=1,
                      env=env)
    for i in range(len(res)):
        best = np.flatnonzero(res.visits[i] == res.visits[i].max())
        assert any(np.array_equal(res.taken[i], res.actions[i, k]) for k in best)


def test_the_visit_target_uses_visit_plus_one_weights():
    actions = np.array([[0.0], [1.0], [3.0]])
    visits = np.array([0.0, 1.0, 3.0])
    mean, std = visit_target(actions, visits, 1e-6)
    w = np.array([1, 2, 4]) / 7
    assert mean[0] == pytest.approx(w @ actions[:, 0])
    assert std[0] == pytest.approx(np.sqrt(w @ (actions[:, 0] - mean[0]) ** 2))


def test_gaussian_kl_closed_form_matches_monte_carlo():
    rng = np.random.default_rng(0)
    mp, sp = np.array([0.2, -0.5]), np.array([0.7, 1.3])
    mq, sq = np.array([0.0, 0.1]), np.array([1.0, 0.9])
    x = mp + sp * rng.standard_normal((400_000, 2))
    logp = -0.5 * ((x - mp) / sp) ** 2 - np.log(sp)
    logq = -0.5 * ((x - mq) / sq) ** 2 - np.log(sq)
    mc = (logp - logq).sum(axis=1).mean()
    assert gaussian_kl(mp, sp, mq, sq) == pytest.approx(mc, abs=5e-3)
    assert gaussian_kl(mp, sp, mp, sp) == pytest.approx(0.0, abs=1e-12)


def test_terminal_children_are_worth_zero_and_not_expanded(hopper):
    env, policy, _ = hopper
    # A Hopper about to fall: tilted beyond the healthy angle after one step for most actions.
    env.reset(seed=0)
    env.data.qpos[2] = 0.19
    env.data.qvel[2] = 3.0
    import mujoco
    mujoco.mj_forward(env.model, env.data)
    state = env.snapshot()
    tree = MCTS(env, policy.numpy(), SearchConfig(num_actions=8, simulations=8),
                np.random.default_rng(0))
    tree.set_root(state)
    tree.search()
    root = tree.root
    dead = root.children.terminated
    assert dead.any()
    np.testing.assert_array_equal(root.child_value[dead], 0.0)
    for k in np.flatnonzero(dead):
        assert root.child(k).terminated and not root.child(k).expanded


def _searched_root(env, fast, settings, start, seed):
    """A tree with its root at ``start``, searched once (one step's search)."""
    from polish_dist.algorithm.search.trees import search_tree

    tree = search_tree(env, fast, settings, np.random.default_rng(seed))
    tree.set_root(start)
    tree.search()
    return tree


def test_refinements_redraw_the_root_around_its_q_weighted_mean(hopper):
    """Each refinement re-draws the root's K around the Q-weighted mean of the previous draw
    (the centre first among them), at one more expansion's cost."""
    from polish_dist.algorithm.learning.targets import q_weights

    env, policy, start = hopper
    fast = policy.numpy()
    one = SearchConfig(num_actions=9, simulations=0, rollout_steps=3)
    first = _searched_root(env, fast, one, start, 3)
    twice = SearchConfig(num_actions=9, simulations=0, rollout_steps=3, refinements=1,
                         refine_temperature=2.0)
    refined = _searched_root(env, fast, twice, start, 3)
    # the same first draw (same rng), then a second around its Q-weighted mean
    centre = q_weights(first.root.q, 2.0) @ first.root.actions
    np.testing.assert_allclose(refined.root.actions[0], centre, atol=1e-12)
    sampled = refined.root.actions[1:]
    np.testing.assert_allclose(sampled.mean(axis=0), centre, atol=1e-12)  # antithetic pairs
    assert refined.env_steps >= first.env_steps + 9  # the second draw's K children, counted
    assert not np.allclose(centre, fast.mean(start.obs))


@pytest.mark.parametrize("key,value", [("num_actions", 0), ("rollout_steps", -1), ("guard", "always"),
                                       ("refinements", -1), ("refine_temperature", 0.0),
                                       ("smooth_samples", -1), ("smooth_scale", 0.0),
                                       ("simulations", -1), ("discount", 0.0),
                                       ("dirichlet_weight", 1.5), ("backup", "median")])
def test_bad_search_settings_name_the_value(key, value):
    with pytest.raises(ConfigError, match=f"search.{key} = {value!r}"):
        SearchConfig(**{key: value})


def test_segment_length_below_one_is_refused(hopper):
    env, policy, start = hopper
    with pytest.raises(ConfigError, match="t = 0"):
        run_segment(start, policy, 0, SearchConfig(), seed=0, env=env)


def test_search_improves_on_a_weak_policy(weak_hopper_policy):
    """From fixed start states along the policy's own rollouts, the search's segment return
    beats the policy's own (sampled, as it is rolled out) return from the same states by a clear
    margin, and is no worse than the policy's deterministic mean action."""
    env = SnapshotEnv("Hopper-v5")
    policy = Policy.load_sb3(weak_hopper_policy)
    fast = policy.numpy()
    rng = np.random.default_rng(0)
    starts = []
    for episode in range(4):
        obs = env.reset(seed=episode)
        for i in range(100):
            if i % 25 == 0:
                starts.append(env.snapshot())
            r = env.step(fast.sample(fast.mean(obs), 1, rng)[0])
            obs = r.obs
            if r.terminated or r.truncated:
                break
    starts = starts[:10]
    assert len(starts) >= 8
    results = [run_segment(s, fast, 32, SearchConfig(), seed=i, env=env)
               for i, s in enumerate(starts)]
    search = np.mean([r.search_return for r in results])
    own = np.mean([r.policy_return for r in results])
    own_mean_action = np.mean([r.policy_mean_return for r in results])
    wins = np.mean([r.search_return > r.policy_return for r in results])
    assert search > 1.05 * own, (search, own)
    assert wins >= 0.7, wins
    assert search >= 0.98 * own_mean_action, (search, own_mean_action)


def test_antithetic_samples_average_to_the_policy_mean(hopper):
    env, policy, start = hopper
    res = run_segment(start, policy, 2, SearchConfig(num_actions=9), seed=0, env=env)
    fast = policy.numpy()
    for i in range(len(res)):
        sampled = res.actions[i, 1:]  # child 0 is the mean action itself
        np.testing.assert_allclose(sampled.mean(axis=0), fast.mean(res.obs[i]), atol=1e-12)
        assert not np.allclose(sampled, sampled[0])  # but they are spread out
    plain = run_segment(start, policy, 2, SearchConfig(num_actions=9, antithetic=False), seed=0,
                        env=env)
    assert np.abs(plain.actions[0, 1:].mean(axis=0) - fast.mean(plain.obs[0])).max() > 1e-3


def test_a_smoothed_score_averages_q_over_nearby_copies_of_the_state(hopper):
    """With smooth_samples = M, each candidate's Q is its mean over the exact state and M
    perturbed copies, the same copies for every candidate; the draws, the children (the state
    the expert steps to) and their own values are the exact state's, and the cost is M + 1
    expansions. A scale too small to move the physics gives the exact state's Q back."""
    from polish_dist.algorithm.search.leaf_rollouts import leaf_values

    env, policy, start = hopper
    fast = policy.numpy()
    exact = SearchConfig(num_actions=6, simulations=0, rollout_steps=3)
    plain = _searched_root(env, fast, exact, start, 4)
    smooth = SearchConfig(num_actions=6, simulations=0, rollout_steps=3, smooth_samples=2,
                          smooth_scale=0.01)
    tree = _searched_root(env, fast, smooth, start, 4)
    np.testing.assert_array_equal(tree.root.actions, plain.root.actions)  # drawn first
    np.testing.assert_array_equal(tree.root.children.rewards, plain.root.children.rewards)
    np.testing.assert_array_equal(tree.root.child_value, plain.root.child_value)
    assert tree.env_steps == 3 * plain.env_steps  # (no candidate falls within 3 steps here)
    # the same two copies, redrawn from the rng the search left after sampling
    rng = np.random.default_rng(4)
    fast.sample(fast.mean(start.obs), 5, rng, True, std=plain.std)
    q = [plain.root.q]
    for _ in range(2):
        near = env.perturbed(start, 0.01, rng)
        kids = env.expand(near, plain.root.actions)
        v, _ = leaf_values(env, fast, kids, 3, exact.discount)
        q.append(kids.rewards * fast.reward_scale + exact.discount * v)
    np.testing.assert_allclose(tree.root.q, np.mean(q, axis=0), rtol=1e-12)
    assert not np.allclose(tree.root.q, plain.root.q)
    tiny = SearchConfig(num_actions=6, simulations=0, rollout_steps=3, smooth_samples=2,
                        smooth_scale=1e-14)
    same = _searched_root(env, fast, tiny, start, 4)
    np.testing.assert_allclose(same.root.q, plain.root.q, rtol=1e-9, atol=1e-9)


def test_a_smoothed_score_needs_a_simulator_state():
    from polish_dist.algorithm.envs.emulated import EmulatedEnv
    from polish_dist.errors import EnvError

    env = EmulatedEnv("Hopper-v5", step_seconds=1e-6)
    policy = Policy.create(env.observation_space, env.action_space, "Hopper-v5", seed=0)
    with pytest.raises(EnvError, match="search.smooth_samples = 2: EmulatedEnv"):
        MCTS(env, policy.numpy(), SearchConfig(smooth_samples=2), np.random.default_rng(0))
