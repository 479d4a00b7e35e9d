"""Seeing the policy and handing it to other tools: rl-zoo3's loader on an export, and a
rendered episode."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.export import export_zoo
from polish_dist.algorithm.policy import ObsNormalizer, Policy


@pytest.fixture
def normalised_policy(weak_hopper_policy):
    policy = Policy.load_sb3(weak_hopper_policy)
    policy.env_id = "Hopper-v5"
    rng = np.random.default_rng(0)
    policy.obs_norm = ObsNormalizer(rng.normal(size=11), rng.uniform(0.5, 2.0, size=11))
    return policy


def test_rl_zoo3_loads_an_export_and_acts_as_the_policy(normalised_policy, tmp_path):
    pytest.importorskip("rl_zoo3")
    from rl_zoo3 import ALGOS, create_test_env, get_saved_hyperparams
    from rl_zoo3.utils import get_model_path

    exp_dir = export_zoo(normalised_policy, tmp_path / "zoo", source="test")
    assert exp_dir.name == "Hopper-v5_1"
    # rl-zoo3's own loading path, as rl_zoo3.enjoy runs it
    _, model_path, log_path = get_model_path(1, str(tmp_path / "zoo"), "ppo", "Hopper-v5")
    hyperparams, stats_path = get_saved_hyperparams(os.path.join(log_path, "Hopper-v5"),
                                                    test_mode=True)
    assert hyperparams["normalize"] and stats_path is not None
    env = create_test_env("Hopper-v5", n_envs=1, stats_path=stats_path, seed=3,
                          should_render=False, hyperparams=hyperparams, env_kwargs={})
    model = ALGOS["ppo"].load(model_path, device="cpu")
    raw = SnapshotEnv("Hopper-v5")
    raw_obs = raw.reset(seed=3)
    obs = env.reset()
    np.testing.assert_allclose(env.get_original_obs()[0], raw_obs, atol=1e-6)
    action, _ = model.predict(obs, deterministic=True)
    ours = np.clip(normalised_policy.numpy().mean(raw_obs), -1, 1)
    np.testing.assert_allclose(action[0], ours, atol=1e-5)
    # a second export of the same env gets the next experiment number
    assert export_zoo(normalised_policy, tmp_path / "zoo").name == "Hopper-v5_2"


def test_export_cli_names_the_enjoy_command(weak_hopper_policy, tmp_path, capsys):
    from polish_dist.cli import main

    assert main(["export", str(weak_hopper_policy), "--zoo", str(tmp_path / "z"), "--env",
                 "Hopper-v5"]) == 0
    out = capsys.readouterr().out
    assert "rl_zoo3.enjoy --algo ppo --env Hopper-v5" in out
    assert (tmp_path / "z" / "ppo" / "Hopper-v5_1" / "Hopper-v5.zip").is_file()


def _osmesa() -> bool:
    import ctypes.util

    return ctypes.util.find_library("OSMesa") is not None


@pytest.mark.skipif(not _osmesa(), reason="OSMesa (libosmesa6) is not installed")
@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_eval_renders_a_video_headless(weak_hopper_policy, tmp_path, suffix):
    # In a fresh process: MuJoCo picks its GL backend when it is imported.
    out = tmp_path / f"episode{suffix}"
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    proc = subprocess.run(
        [sys.executable, "-m", "polish_dist.cli", "eval", str(weak_hopper_policy), "--env",
         "Hopper-v5", "--episodes", "1", "--max-episode-steps", "40", "--video", str(out),
         "--video-size", "64", "--video-stride", "2"],
        capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "video:" in proc.stdout and out.is_file()
    import imageio.v2 as imageio

    if suffix == ".gif":
        frames = imageio.mimread(out)
    else:  # (the reader's length is unknown: list() would try to allocate inf)
        frames = [f for f in imageio.get_reader(str(out), "ffmpeg")]
    steps = int(proc.stdout.split(" in ")[1].split(" steps")[0].split()[-1])
    assert len(frames) == 1 + (steps + 1) // 2  # the reset frame, every 2nd step, the last
    assert frames[0].shape[:2] == (64, 64)
    assert np.asarray(frames[-1]).std() > 0  # a picture, not a blank


def test_video_refuses_an_unknown_format(weak_hopper_policy, tmp_path, capsys):
    from polish_dist.cli import main

    rc = main(["eval", str(weak_hopper_policy), "--env", "Hopper-v5", "--episodes", "1",
               "--max-episode-steps", "5", "--video", str(tmp_path / "x.avi")])
    assert rc == 2
    assert "x.avi" in capsys.readouterr().err


def test_eval_writes_each_episodes_return_by_reset_and_keeps_an_existing_file(
        weak_hopper_policy, tmp_path, capsys):
    import json

    from polish_dist.api import evaluate, evaluate_episodes
    from polish_dist.cli import main

    out = tmp_path / "returns.json"
    run = ["eval", str(weak_hopper_policy), "--env", "Hopper-v5", "--episodes", "3",
           "--seed", "70", "--max-episode-steps", "20", "--returns", str(out)]
    assert main(run) == 0
    row = json.loads(out.read_text())
    assert row["seeds_from"] == 70 and row["episodes"] == 3 and row["T"] == 20
    # the same episodes as the Python API's, reset by reset
    assert row["returns"] == pytest.approx(list(evaluate(
        weak_hopper_policy, episodes=3, env_id="Hopper-v5", seed=70, max_episode_steps=20)[2]))
    # and each episode's length: T where the horizon cut it, fewer where the env ended it
    assert row["lengths"] == [n for _, n in evaluate_episodes(
        weak_hopper_policy, episodes=3, env_id="Hopper-v5", seed=70, max_episode_steps=20)]
    assert all(1 <= n <= 20 for n in row["lengths"])
    capsys.readouterr()
    assert main(run) == 2  # a second evaluation never replaces the first's file
    assert "exists" in capsys.readouterr().err and json.loads(out.read_text()) == row


AGENT_IN_FRAME = r"""
import os, sys, json
os.environ.setdefault("MUJOCO_GL", "osmesa")
import mujoco, numpy as np
from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.video import TrackingCamera

def agent_pixels(env, camera):
    # the share of pixels that change when the agent's geoms are made invisible
    m = env.unwrapped.model
    with_agent = camera.frame()
    alpha, material = m.geom_rgba[:, 3].copy(), m.geom_matid.copy()
    agent = m.geom_bodyid != 0
    m.geom_rgba[agent, 3] = 0.0
    m.geom_matid[agent] = -1  # a material's colour would show through
    without = camera.frame()
    m.geom_rgba[:, 3], m.geom_matid[:] = alpha, material
    return float(np.mean(np.any(with_agent != without, axis=-1)))

out = {}
for env_id in sys.argv[1:]:
    env = SnapshotEnv(env_id, {"render_mode": "rgb_array", "width": 96, "height": 96})
    env.reset(seed=0)
    camera = TrackingCamera(env)
    d = env.unwrapped.data
    start = agent_pixels(env, camera)
    lookat = camera.viewer.cam.lookat.copy()  # where the view began
    d.qpos[0] += 15.0  # the agent 15 m along x, as after a good episode
    mujoco.mj_forward(env.unwrapped.model, d)
    tracked = agent_pixels(env, camera)
    camera.viewer.cam.type = mujoco.mjtCamera.mjCAMERA_FREE  # what gymnasium's render does:
    camera.viewer.cam.lookat[:] = lookat  # the view stays where the episode began
    free = agent_pixels(env, camera)
    out[env_id] = [start, tracked, free]
print(json.dumps(out))
"""


@pytest.mark.skipif(not _osmesa(), reason="OSMesa (libosmesa6) is not installed")
def test_the_video_camera_follows_the_agent(tmp_path):
    envs = ["Hopper-v5", "Walker2d-v5", "Ant-v5", "HalfCheetah-v5", "Swimmer-v5"]
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    shares = {}
    for env_id in envs:  # a process each: OSMesa renders only the first env's GL context
        proc = subprocess.run([sys.executable, "-c", AGENT_IN_FRAME, env_id],
                              capture_output=True, text=True, env=env, timeout=300)
        assert proc.returncode == 0, proc.stderr
        shares.update(json.loads(proc.stdout.strip().splitlines()[-1]))
    for env_id, (start, tracked, free) in shares.items():
        assert start > 0.01, env_id  # the agent fills part of the first frame
        assert tracked > 0.5 * start, (env_id, start, tracked)  # and is still there 15 m on
        assert free < 0.2 * start, (env_id, start, free)  # a fixed view would have lost it
