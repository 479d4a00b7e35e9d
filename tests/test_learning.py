import numpy as np
import pytest
import torch

from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.errors import ConfigError, NumericalError
from polish_dist.algorithm.learning.dataset import Dataset, gae_targets
from polish_dist.algorithm.learning.losses import clipped_value_loss, gaussian_entropy, gaussian_kl
from polish_dist.algorithm.learning.update import PolicyUpdate, TrainConfig
from polish_dist.algorithm.policy import Policy
from polish_dist.algorithm.search.settings import SearchConfig
from polish_dist.algorithm.segments import gaussian_kl as numpy_kl
from polish_dist.algorithm.segments import run_segment


def test_torch_kl_and_entropy_match_closed_forms():
    rng = np.random.default_rng(0)
    mp, mq = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    log_sp, sq = rng.normal(size=3) * 0.3, rng.uniform(0.2, 2, size=(5, 3))
    ours = gaussian_kl(torch.tensor(mp), torch.tensor(log_sp), torch.tensor(mq),
                       torch.log(torch.tensor(sq)))
    np.testing.assert_allclose(ours.numpy(), numpy_kl(mp, np.exp(log_sp), mq, sq), rtol=1e-10)
    p = torch.distributions.Normal(torch.tensor(mp), torch.exp(torch.tensor(log_sp)))
    q = torch.distributions.Normal(torch.tensor(mq), torch.tensor(sq))
    ref = torch.distributions.kl_divergence(p, q).sum(-1)
    np.testing.assert_allclose(ours.numpy(), ref.numpy(), rtol=1e-10)
    np.testing.assert_allclose(gaussian_entropy(torch.tensor(log_sp)).item(),
                               p.entropy()[0].sum().item(), rtol=1e-10)


def test_gae_targets_by_hand():
    r = np.array([1.0, 2.0])
    v = np.array([0.5, 0.25])
    g, lam = 0.9, 0.8
    d1 = 2.0 + g * 3.0 - 0.25
    d0 = 1.0 + g * 0.25 - 0.5
    expected = np.array([d0 + g * lam * d1 + 0.5, d1 + 0.25])
    np.testing.assert_allclose(gae_targets(r, v, 3.0, g, lam), expected)
    # lambda = 1 with a terminal end is the discounted return
    np.testing.assert_allclose(gae_targets(r, v, 0.0, g, 1.0), [1 + g * 2, 2])


def test_value_clip_limits_the_update():
    old, target = torch.tensor([0.0]), torch.tensor([10.0])
    far = torch.tensor([5.0], requires_grad=True)
    loss = clipped_value_loss(far, old, target, clip=0.2)
    loss.backward()
    assert far.grad.item() == 0.0  # beyond the clip towards the target: no more push
    near = torch.tensor([0.1], requires_grad=True)
    clipped_value_loss(near, old, target, clip=0.2).backward()
    assert near.grad.item() < 0


@pytest.fixture(scope="module")
def search_dataset():
    env = SnapshotEnv("Hopper-v5")
    policy = Policy.create(env.observation_space, env.action_space, "Hopper-v5", seed=0)
    segments = []
    for i in range(3):
        env.reset(seed=i)
        segments.append(run_segment(env.snapshot(), policy, 10,
                                    SearchConfig(num_actions=8, simulations=4), seed=i, env=env))
    return policy, Dataset.from_segments(segments, 0.99, 0.95), segments


def test_dataset_rows_follow_segment_order(search_dataset):
    _, data, segments = search_dataset
    assert len(data) == sum(len(s) for s in segments)
    np.testing.assert_array_equal(data.obs[: len(segments[0])], segments[0].obs)
    both = data.concat(data)
    assert len(both) == 2 * len(data)


def test_training_lowers_the_kl_to_the_search_targets(search_dataset):
    policy, data, _ = search_dataset
    trainer = PolicyUpdate(policy, TrainConfig(learning_rate=3e-3, epochs=30, batch_size=16,
                                        entropy_coef=0.0), seed=0)
    before = trainer.losses_on(data)
    stats = trainer.train(data)
    after = trainer.losses_on(data)
    assert stats["updates"] == 30 * int(np.ceil(len(data) / 16))
    assert after["kl"] < 0.7 * before["kl"], (before["kl"], after["kl"])
    assert after["value_loss"] < before["value_loss"]


def test_training_with_the_papers_entropy_term_lowers_the_kl_too(search_dataset):
    env = SnapshotEnv("Hopper-v5")
    policy = Policy.create(env.observation_space, env.action_space, "Hopper-v5", seed=0)
    _, data, _ = search_dataset
    trainer = PolicyUpdate(policy, TrainConfig(epochs=20, batch_size=16, entropy_coef=1.0), seed=0)
    before = trainer.losses_on(data)["kl"]
    trainer.train(data)
    assert trainer.losses_on(data)["kl"] < before


def test_training_is_deterministic_given_the_seed(search_dataset):
    _, data, _ = search_dataset
    env = SnapshotEnv("Hopper-v5")
    weights = []
    for _ in range(2):
        policy = Policy.create(env.observation_space, env.action_space, "Hopper-v5", seed=1)
        PolicyUpdate(policy, TrainConfig(epochs=2, batch_size=8), seed=3).train(data)
        weights.append(policy.get_weights())
    for k in weights[0]:
        np.testing.assert_array_equal(weights[0][k], weights[1][k])


def test_nan_in_the_dataset_is_detected(search_dataset):
    policy, data, _ = search_dataset
    bad = Dataset.from_dict(data.to_dict())
    bad.target_mean = bad.target_mean.copy()
    bad.target_mean[3, 1] = np.nan
    with pytest.raises(NumericalError, match="target_mean"):
        PolicyUpdate(policy, TrainConfig()).train(bad)


@pytest.mark.parametrize("key,value", [("learning_rate", 0.0), ("batch_size", 0), ("epochs", 0),
                                       ("gae_lambda", 1.5), ("on_nonfinite", "ignore")])
def test_bad_train_settings_name_the_value(key, value):
    with pytest.raises(ConfigError, match=f"train.{key}"):
        TrainConfig(**{key: value})


def test_nonfinite_weights_are_rolled_back(search_dataset):
    env = SnapshotEnv("Hopper-v5")
    policy = Policy.create(env.observation_space, env.action_space, "Hopper-v5", seed=2)
    _, data, _ = search_dataset
    trainer = PolicyUpdate(policy, TrainConfig(epochs=3, batch_size=16), seed=0)
    real_step = trainer.optimizer.step
    before_each_step = []

    def poisoned_step():
        before_each_step.append(policy.get_weights())
        real_step()
        if len(before_each_step) == 4:  # the fourth update leaves a NaN in a weight
            with torch.no_grad():
                policy.torch.action_net.weight[0, 0] = float("nan")

    trainer.optimizer.step = poisoned_step
    with pytest.raises(NumericalError, match="non-finite weights"):
        trainer.train(data)
    after = policy.get_weights()
    for key, value in before_each_step[3].items():
        np.testing.assert_array_equal(after[key], value)  # the last finite weights


def test_skip_mode_skips_the_bad_minibatch(search_dataset):
    env = SnapshotEnv("Hopper-v5")
    policy = Policy.create(env.observation_space, env.action_space, "Hopper-v5", seed=2)
    _, data, _ = search_dataset
    bad = Dataset.from_dict(data.to_dict())
    bad.value_target = bad.value_target.copy()
    bad.value_target[0] = np.inf
    start = policy.get_weights()
    stats = PolicyUpdate(policy, TrainConfig(epochs=2, batch_size=8, on_nonfinite="skip"),
                    seed=0).train(bad)
    assert stats["skipped_batches"] == 2  # the batch holding row 0, once per epoch
    assert stats["updates"] == 2 * int(np.ceil(len(bad) / 8)) - 2
    after = policy.get_weights()
    assert all(np.isfinite(v).all() for v in after.values())
    assert any(not np.array_equal(after[k], start[k]) for k in after)
