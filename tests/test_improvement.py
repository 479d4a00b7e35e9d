"""The learning step moves the policy only where the search has evidence, and only as far as it
says: controls for the targets and the trust region."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from polish_dist.config import from_dict
from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.algorithm.learning.learner import run_policy
from polish_dist.algorithm.learning.dataset import Dataset
from polish_dist.algorithm.learning.settings import TrainConfig
from polish_dist.algorithm.learning.targets import TargetSpec, q_weights, search_target
from polish_dist.algorithm.learning.update import PolicyUpdate
from polish_dist.algorithm.policy import Policy
from polish_dist.algorithm.rollout import episode_returns, rollout
from polish_dist.algorithm.search.settings import SearchConfig
from polish_dist.algorithm.segments import run_segment
from polish_dist.reference import learner_for


def _config(**train):
    return from_dict({"env": {"id": "Hopper-v5", "max_episode_steps": 60},
                      "algo": {"segment_length": 8, "rollouts": 2},
                      "train": {"epochs": 4, "batch_size": 32, "entropy_coef": 0.0, **train},
                      "eval": {"episodes": 2}})


@pytest.fixture(scope="module")
def searched(weak_hopper_policy):
    """One iteration's search data from a briefly trained policy."""
    env = SnapshotEnv("Hopper-v5", max_episode_steps=60)
    policy = Policy.load_sb3(weak_hopper_policy)
    fast = policy.numpy()
    settings = SearchConfig(num_actions=8, simulations=4)
    trajectories = [rollout(env, fast, 8, seed) for seed in (1, 2)]
    segments = [run_segment(s, fast, 8, settings, seed=i, env=env)
                for i, s in enumerate(s for tr in trajectories for s in tr.starts)]
    return env, segments, trajectories


def _actor(policy: Policy) -> dict:
    return {k: v.detach().clone() for k, v in policy.torch.state_dict().items()
            if not k.startswith(("mlp_extractor.value_net", "value_net"))}


def test_uniform_weights_leave_the_policy_exactly_unchanged(searched, weak_hopper_policy):
    # Evidence that prefers nothing (every Q equal): the target is the policy itself, so the
    # actor's weights, and therefore its evaluation, must not move at all.
    env, segments, trajectories = searched
    flat = [_with(seg, q=np.zeros_like(seg.q)) for seg in segments]
    policy = Policy.load_sb3(weak_hopper_policy)
    before = _actor(policy)
    ev_before = episode_returns(env, policy.numpy(), 2, seed=5)
    learner = learner_for(_config(target="q", target_form="shift"), policy)
    stats = learner.train(flat, 1, trajectories)
    assert stats.updates > 0
    after = _actor(policy)
    for k in before:
        assert torch.equal(before[k], after[k]), k
    assert episode_returns(env, policy.numpy(), 2, seed=5) == ev_before


def test_shift_target_is_the_policy_when_weights_are_uniform(searched):
    _, segments, _ = searched
    seg = segments[0]
    low, high = np.full(3, -1.0), np.full(3, 1.0)
    mean, std, w = search_target(TargetSpec("q", "shift"), seg.actions, seg.visits,
                                 np.zeros_like(seg.q), seg.policy_mean, seg.policy_std, low, high)
    np.testing.assert_allclose(w, 1.0 / seg.q.shape[1])
    np.testing.assert_allclose(mean, seg.policy_mean, atol=1e-12)
    np.testing.assert_allclose(std, np.broadcast_to(seg.policy_std, std.shape), rtol=1e-12)


def test_q_weights_prefer_higher_q_and_temperature_sharpens():
    q = np.array([[0.0, 1.0, 2.0, 3.0]])
    w1, w_half = q_weights(q, 1.0), q_weights(q, 0.5)
    assert np.all(np.diff(w1[0]) > 0)
    assert w_half[0, -1] > w1[0, -1]
    np.testing.assert_allclose(q_weights(np.ones((1, 4)), 1.0), 0.25)


def test_saturated_dimension_carries_no_signal():
    # Dimension 1 is beyond the bound for every sample: the env sees one value, so the clipped
    # shift target leaves the policy's mean there exactly where it was.
    rng = np.random.default_rng(0)
    mean = np.array([[0.0, 3.0]])
    actions = mean[:, None, :] + 0.3 * rng.standard_normal((1, 16, 2))
    q = rng.standard_normal((1, 16))
    low, high = np.full(2, -1.0), np.full(2, 1.0)
    t_mean, t_std, _ = search_target(TargetSpec("q", "shift", clip=True), actions,
                                     np.zeros((1, 16)), q, mean, np.array([0.3, 0.3]), low, high)
    assert t_mean[0, 1] == 3.0 and t_std[0, 1] == pytest.approx(0.3)
    assert t_mean[0, 0] != 0.0
    unclipped, _, _ = search_target(TargetSpec("q", "shift", clip=False), actions,
                                    np.zeros((1, 16)), q, mean, np.array([0.3, 0.3]), low, high)
    assert unclipped[0, 1] != 3.0  # without clipping, the weights' noise moves it


def _with(seg, **changes):
    import dataclasses

    return dataclasses.replace(seg, **changes)


def _shifted_dataset(policy: Policy, obs: np.ndarray, delta: np.ndarray) -> Dataset:
    fast = policy.numpy()
    mean = fast.mean(obs)
    std = np.broadcast_to(fast.std, mean.shape).copy()
    value = fast.value(obs)
    return Dataset(obs=obs, target_mean=mean + delta, target_std=std, old_value=value,
                   value_target=value, search_mean=mean, search_std=std)


@pytest.mark.parametrize("knob, coef, lo, hi", [
    ("kl_coef", 0.0, 0.6, 1.05), ("kl_coef", 1.0, 0.3, 0.6),
    ("anchor_coef", 0.0, 0.6, 1.05), ("anchor_coef", 1.0, 0.3, 0.6)])
def test_known_better_target_moves_the_policy_toward_it_and_no_further(
        searched, weak_hopper_policy, knob, coef, lo, hi):
    # Every target asks for +0.3 std in the first action dimension. Without a trust region the
    # policy moves (nearly) all the way and not past it; with KL(pi_old || pi) at weight 1 the
    # optimum is halfway. The other dimensions stay put. The anchor is the same KL on rollout
    # states drawn like the searched ones (here: the same states), so it holds it halfway
    # too; at weight 0 the rollouts change nothing.
    from polish_dist.algorithm.learning.dataset import RolloutData

    _, segments, _ = searched
    obs = np.concatenate([s.obs for s in segments])
    policy = Policy.load_sb3(weak_hopper_policy)
    std = policy.numpy().std
    delta = np.zeros(std.shape)
    delta[0] = 0.3 * std[0]
    data = _shifted_dataset(policy, obs, delta)
    rollouts = None
    if knob == "anchor_coef":
        zeros = np.zeros(len(obs))
        rollouts = RolloutData(obs=obs, actions=policy.numpy().mean(obs), old_log_prob=zeros,
                               advantage=zeros, old_value=zeros, value_target=zeros)
    before = policy.numpy().mean(obs)
    settings = TrainConfig(epochs=150, batch_size=64, entropy_coef=0.0, learning_rate=1e-3,
                           **{knob: coef})
    assert settings.uses_rollouts == (knob == "anchor_coef" and coef > 0)
    stats = PolicyUpdate(policy, settings, seed=0).train(data, rollouts)
    assert ("anchor_kl" in stats) == (knob == "anchor_coef" and coef > 0)
    moved = (policy.numpy().mean(obs) - before).mean(axis=0) / delta[0]
    assert lo < moved[0] < hi
    assert np.all(np.abs(moved[1:]) < 0.1)


ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
POLICY = ROOT / "policies" / "Hopper-v5" / "ppo.zip"


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["paired", "ratchet"])
def test_a_short_run_from_a_decent_policy_never_ends_below_its_start(mode):
    # The committed 2M-step PPO policy, a small POLISH run (T = 200): the validated learning
    # step may only keep updates that do no worse on its validation episodes (paired: than the
    # policy in use on the same fresh episodes; ratchet: than the best kept score on fixed
    # ones), and the evaluation (other episodes) ends no lower than 5% under its start.
    from polish_dist.reference import run_reference

    cfg = from_dict({"env": {"id": "Hopper-v5", "max_episode_steps": 200},
                     "policy": {"init": str(POLICY)},
                     "algo": {"iterations": 3, "segment_length": 16, "rollouts": 2},
                     "validation": {"mode": mode, "episodes": 5},
                     "search": {"num_actions": 16, "simulations": 4},
                     "eval": {"episodes": 5}})
    history = run_reference(cfg).history
    bar = history[0]["validation/return_mean"]
    assert (bar is None) == (mode == "paired")
    for r in history[1:]:
        score = r["validation/return_mean"]
        against = r["validation/incumbent_mean"]
        if r["train/accepted"]:  # (paired: by >= 1 standard error of the difference)
            assert score >= against
        if mode == "ratchet":
            assert bool(r["train/accepted"]) == (score >= against)
            assert against == bar
            bar = score if r["train/accepted"] else bar
        # every validation episode is paid in real env steps (at most T each)
        assert 0 < r["env_steps/validation"] <= (2 if mode == "paired" else 1) * 5 * 200
    start, end = history[0]["eval/return_mean"], history[-1]["eval/return_mean"]
    assert end >= 0.95 * start, (start, end)


def test_real_env_steps_are_the_rollouts_and_the_validation_episodes():
    from polish_dist.reference import run_reference
    from polish_dist.algorithm.rollout import episodes

    cfg = _config().replace(**{"algo.iterations": 2, "validation.episodes": 3,
                               "search.num_actions": 4, "search.simulations": 2})
    run = run_reference(cfg)
    env = SnapshotEnv("Hopper-v5", max_episode_steps=60)
    history = run.history
    real = 0
    for r in history[1:]:
        assert r["env_steps/rollout"] == round(r["rollout/length_mean"] * 2)
        # the paired check: both policies on the iteration's 3 fresh episodes, never more
        # than 2 x 3 x T steps, and all of them counted
        assert 3 * 2 <= r["env_steps/validation"] <= 2 * 3 * 60
        real += r["env_steps/rollout"] + r["env_steps/validation"]
        assert r["env_steps/real_total"] == real
        assert r["env_steps/search"] == r["search/env_steps"] + r["search/guard_env_steps"]
    assert history[-1]["env_steps/total"] == real + history[-1]["env_steps/search_total"]
    # iteration 1's check ran the initial policy on the run seed's validation draws, from its
    # first seed + 3: its episodes' lengths are in the count, the candidate's the rest
    initial = run_policy(cfg.policy, env, cfg.run.seed).numpy()
    first = cfg.validation.first_seed(cfg.run.seed) + 3
    theirs = sum(n for _, n in episodes(env, initial, 3, first))
    assert 3 <= history[1]["env_steps/validation"] - theirs <= 3 * 60


def test_the_noise_control_moves_targets_as_far_as_asked_in_no_direction(searched,
                                                                        weak_hopper_policy):
    env, segments, trajectories = searched
    searched_shift = learner_for(_config(), Policy.load_sb3(weak_hopper_policy)).train(
        segments, 1, trajectories).target_shift
    assert searched_shift > 0
    learner = learner_for(_config(target_noise=0.25), Policy.load_sb3(weak_hopper_policy))
    stats = learner.train(segments, 1, trajectories)
    # the search's own shift is still reported; the targets trained on are the noise
    assert stats.target_shift == pytest.approx(searched_shift)
    assert stats.trained_shift == pytest.approx(0.25, rel=0.15)
    again = learner_for(_config(target_noise=0.25), Policy.load_sb3(weak_hopper_policy))
    assert again.train(segments, 1, trajectories).trained_shift == stats.trained_shift


def test_the_flip_control_moves_the_policy_against_the_search_by_as_much(searched,
                                                                        weak_hopper_policy):
    # train.target_scale = -1: the same per-state offsets negated. The step is the same size
    # and the policy's mean moves the other way where the search looked.
    env, segments, trajectories = searched
    obs = np.concatenate([g.obs for g in segments])
    before = Policy.load_sb3(weak_hopper_policy).numpy().mean(obs)
    moved = {}
    for scale in (1.0, -1.0):
        learner = learner_for(_config(target_scale=scale), Policy.load_sb3(weak_hopper_policy))
        stats = learner.train(segments, 1, trajectories)
        assert stats.trained_shift == pytest.approx(stats.target_shift)
        moved[scale] = learner.policy.numpy().mean(obs) - before
    assert np.abs(moved[1.0]).mean() > 0
    along = float(np.sum(moved[1.0] * moved[-1.0]))
    assert along < -0.5 * float(np.sum(moved[1.0] ** 2)), along


def test_the_first_command_improves_its_policy():
    # configs/smoke.yaml, the README's first command, in the reference loop (which the
    # distributed run equals): from the committed weak policy, the evaluation ends above its
    # start with updates kept.
    from polish_dist.reference import run_reference
    from polish_dist.config import load_config

    history = run_reference(load_config(ROOT / "configs" / "smoke.yaml")).history
    start, end = history[0]["eval/return_mean"], history[-1]["eval/return_mean"]
    assert sum(bool(r["train/accepted"]) for r in history[1:]) >= 3
    assert end >= 1.1 * start, (start, end)


def test_revert_puts_back_the_weights_and_the_optimizer(searched, weak_hopper_policy):
    env, segments, trajectories = searched
    policy = Policy.load_sb3(weak_hopper_policy)
    learner = learner_for(_config(target="q"), policy)
    learner.train(segments, 1, trajectories)  # Adam has moments now
    before_w = {k: v.copy() for k, v in policy.get_weights().items()}
    before_opt = __import__("copy").deepcopy(learner.update.state_dict())
    learner.train(segments, 2, trajectories)
    assert any(not np.array_equal(before_w[k], v) for k, v in policy.get_weights().items())
    learner.revert()
    for k, v in policy.get_weights().items():
        np.testing.assert_array_equal(before_w[k], v)
    after_opt = learner.update.state_dict()
    assert after_opt["rng"] == before_opt["rng"]
    for a, b in zip(after_opt["optimizer"]["state"].values(),
                    before_opt["optimizer"]["state"].values()):
        assert torch.equal(a["exp_avg"], b["exp_avg"])
