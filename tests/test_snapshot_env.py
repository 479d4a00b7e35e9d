import pickle

import numpy as np
import pytest

from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.errors import EnvError


def _run(env, actions):
    out = []
    for a in actions:
        r = env.step(a)
        out.append((r.obs.copy(), r.reward, r.terminated, r.truncated))
    return out


@pytest.mark.parametrize("env_id", ["Hopper-v5", "Walker2d-v5", "Ant-v5", "HalfCheetah-v5",
                                    "InvertedPendulum-v5"])
def test_restore_in_fresh_env_after_pickling_is_bit_identical(env_id):
    env = SnapshotEnv(env_id)
    rng = np.random.default_rng(1)
    actions = rng.uniform(env.action_space.low, env.action_space.high, size=(200, env.act_dim))
    env.reset(seed=7)
    first = _run(env, actions[:50])
    snap = pickle.loads(pickle.dumps(env.snapshot()))
    reference = _run(env, actions[50:])
    assert len(first) == 50

    fresh = SnapshotEnv(env_id)
    obs = fresh.restore(snap)
    np.testing.assert_array_equal(obs, first[-1][0])
    replay = _run(fresh, actions[50:])
    for (o1, r1, te1, tr1), (o2, r2, te2, tr2) in zip(reference, replay):
        assert np.array_equal(o1, o2)
        assert r1 == r2
        assert te1 == te2 and tr1 == tr2


def test_snapshot_is_small_and_carries_step_count():
    env = SnapshotEnv("Ant-v5")
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.zeros(env.act_dim))
    snap = env.snapshot()
    assert snap.steps == 5
    assert len(pickle.dumps(snap)) < 8_000  # a few KB, not a copy of mjData


def test_time_limit_is_kept_across_restore():
    env = SnapshotEnv("HalfCheetah-v5", max_episode_steps=10)
    env.reset(seed=0)
    for _ in range(8):
        assert not env.step(np.zeros(env.act_dim)).truncated
    snap = env.snapshot()
    fresh = SnapshotEnv("HalfCheetah-v5", max_episode_steps=10)
    fresh.restore(snap)
    assert not fresh.step(np.zeros(6)).truncated
    assert fresh.step(np.zeros(6)).truncated


def test_unknown_env_id_names_it():
    with pytest.raises(EnvError, match="NoSuchEnv-v0"):
        SnapshotEnv("NoSuchEnv-v0")


def test_env_without_mujoco_state_is_refused_at_start():
    with pytest.raises(EnvError, match="CartPole-v1.*not a MuJoCo env"):
        SnapshotEnv("CartPole-v1")


def test_restore_refuses_a_snapshot_of_another_env():
    hopper = SnapshotEnv("Hopper-v5")
    hopper.reset(seed=0)
    with pytest.raises(EnvError, match="Hopper-v5"):
        SnapshotEnv("Walker2d-v5").restore(hopper.snapshot())


def test_a_non_mujoco_env_is_refused_in_one_line_from_a_fresh_process():
    # In a fresh interpreter nothing has imported gymnasium's MuJoCo submodule yet, which is
    # where the refusal used to crash with an AttributeError instead.
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-m", "polish_dist.cli", "run", "--config", "configs/smoke.yaml",
         "--set", "env.id=Pendulum-v1", "--logdir", "unused-never-written"],
        capture_output=True, text=True, timeout=120,
        cwd=__import__("pathlib").Path(__file__).resolve().parents[1])
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        "polish-dist: error: environment 'Pendulum-v1' is not a MuJoCo env: POLISH's search "
        "needs an exact snapshot/restore of the simulator state, which polish-dist provides "
        "for MuJoCo")
    assert "Traceback" not in proc.stderr


def test_non_finite_simulator_output_is_stopped_except_at_a_terminal_state():
    from polish_dist.errors import NumericalError

    env = SnapshotEnv("Hopper-v5")
    obs, r, done = np.zeros((2, 11)), np.zeros(2), np.array([False, True])
    env._check_finite(obs, r, done, 3)  # all finite
    bad = obs.copy()
    bad[1, 4] = np.nan
    env._check_finite(bad, r, done, 3)  # a terminal state's observation is never used
    bad[0, 0] = np.inf
    with pytest.raises(NumericalError, match="observation from Hopper-v5 at step 3"):
        env._check_finite(bad, r, done, 3)
    with pytest.raises(NumericalError, match="reward"):
        env._check_finite(obs, np.array([0.0, np.nan]), done, 3)
