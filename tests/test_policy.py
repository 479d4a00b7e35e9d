import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.errors import PolicyError
from polish_dist.algorithm.policy import ObsNormalizer, Policy, vecnormalize_path


def _hopper_policy(obs_norm=None):
    env = SnapshotEnv("Hopper-v5")
    return env, Policy.create(env.observation_space, env.action_space, "Hopper-v5", seed=3,
                              obs_norm=obs_norm)


def _torch_forward(policy: Policy, obs: np.ndarray):
    x = policy.obs_norm(obs) if policy.obs_norm else obs
    with torch.no_grad():
        t = torch.as_tensor(x, dtype=torch.float32)
        dist = policy.torch.get_distribution(t)
        value = policy.torch.predict_values(t)
    return dist.distribution.mean.numpy(), dist.distribution.stddev.numpy(), value.numpy()[:, 0]


@pytest.mark.parametrize("normalized", [False, True])
def test_numpy_path_matches_torch_forward(normalized):
    rng = np.random.default_rng(0)
    norm = ObsNormalizer(rng.normal(size=11), rng.uniform(0.5, 2, size=11)) if normalized else None
    env, policy = _hopper_policy(norm)
    with torch.no_grad():  # non-trivial log-std and biases
        policy.torch.log_std.fill_(-0.7)
        for p in policy.torch.parameters():
            p.add_(0.05 * torch.randn_like(p))
    fast = policy.numpy()
    obs = rng.normal(size=(64, 11)) * 2
    mean, std, value = _torch_forward(policy, obs)
    np.testing.assert_allclose(fast.mean(obs), mean, atol=1e-5)
    np.testing.assert_allclose(fast.value(obs), value, atol=1e-5)
    np.testing.assert_allclose(np.broadcast_to(fast.std, mean.shape), std, atol=1e-6)
    for i in range(3):  # one observation at a time
        np.testing.assert_allclose(fast.mean(obs[i]), mean[i], atol=1e-5)
        np.testing.assert_allclose(fast.value(obs[i]), value[i], atol=1e-5)
    # log-density against torch's Normal
    acts = rng.normal(size=(64, 3))
    with torch.no_grad():
        t = torch.as_tensor(policy.obs_norm(obs) if norm else obs, dtype=torch.float32)
        ref = policy.torch.get_distribution(t).log_prob(torch.as_tensor(acts, dtype=torch.float32))
    np.testing.assert_allclose(fast.log_prob(acts, fast.mean(obs)), ref.numpy(), atol=1e-4)


def test_sb3_ppo_zip_loads_as_initial_policy(tmp_path):
    model = PPO("MlpPolicy", gym.make("Hopper-v5"), seed=0, device="cpu")
    model.save(tmp_path / "ppo.zip")
    policy = Policy.load_sb3(tmp_path / "ppo.zip")
    obs = np.random.default_rng(0).normal(size=(5, 11))
    sb3_actions, _ = model.predict(obs, deterministic=True)
    ours = np.clip(policy.numpy().mean(obs), -1, 1)
    np.testing.assert_allclose(ours, sb3_actions, atol=1e-5)


def test_trained_policy_saves_as_zip_that_sb3_opens_and_evaluates(tmp_path):
    rng = np.random.default_rng(1)
    norm = ObsNormalizer(rng.normal(size=11) * 0.1, rng.uniform(0.5, 2, size=11))
    env, policy = _hopper_policy(norm)
    path = policy.save_sb3(tmp_path / "policy.zip")
    assert vecnormalize_path(path).is_file()

    model = PPO.load(path, device="cpu")
    venv = VecNormalize.load(str(vecnormalize_path(path)), DummyVecEnv([lambda: Monitor(gym.make("Hopper-v5"))]))
    venv.training = False
    mean, std = evaluate_policy(model, venv, n_eval_episodes=2)
    assert np.isfinite(mean) and mean > 0
    # SB3 with its VecNormalize reproduces our forward pass.
    obs = rng.normal(size=(4, 11))
    sb3_actions, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
    np.testing.assert_allclose(np.clip(policy.numpy().mean(obs), -1, 1), sb3_actions, atol=1e-5)

    # And it comes back to us with its statistics and env id.
    again = Policy.load_sb3(path)
    assert again.env_id == "Hopper-v5"
    np.testing.assert_allclose(again.obs_norm.mean, norm.mean)
    np.testing.assert_allclose(again.numpy().mean(obs), policy.numpy().mean(obs), atol=1e-6)


def test_vecnormalize_reward_scale_is_read(tmp_path):
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Hopper-v5")]), norm_reward=True)
    venv.ret_rms.var = np.float64(16.0)
    venv.save(tmp_path / "vn.pkl")
    model = PPO("MlpPolicy", venv, device="cpu")
    model.save(tmp_path / "m.zip")
    policy = Policy.load_sb3(tmp_path / "m.zip", vecnormalize=tmp_path / "vn.pkl")
    assert policy.reward_scale == pytest.approx(0.25, rel=1e-6)
    assert policy.obs_norm is not None


def test_shape_mismatch_names_both_envs():
    walker = SnapshotEnv("Walker2d-v5")
    _, hopper_policy = _hopper_policy()
    with pytest.raises(PolicyError, match=r"Hopper-v5.*\(11, 3\).*Walker2d-v5.*\(17, 6\)"):
        hopper_policy.check_fits(walker.obs_dim, walker.act_dim, "Walker2d-v5")


def test_not_a_zip_is_refused(tmp_path):
    bad = tmp_path / "policy.zip"
    bad.write_text("not a model")
    with pytest.raises(PolicyError, match="not an SB3 model"):
        Policy.load_sb3(bad)
