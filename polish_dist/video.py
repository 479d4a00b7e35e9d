"""Watching a policy: one rendered episode of its mean action, written as MP4 or GIF, headless.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when it is imported. Without a display we
ask for OSMesa (software rendering: Debian's ``libosmesa6``; measured here at ~110 ms a frame,
about the same at 240 and 480 pixels), so the default renders every 4th step: a 1000-step
Hopper episode is 250 frames, under half a minute, played back at real time (31 fps).
"""

from __future__ import annotations

import ctypes.util
import os
import time
from pathlib import Path

import numpy as np

from polish_dist.errors import PolishError, first_line

FORMATS = (".mp4", ".gif")


def choose_backend() -> str:
    """Set ``MUJOCO_GL`` for headless rendering unless the user has; call before mujoco is
    imported. Returns the backend; a one-line error when no renderer is installed."""
    backend = os.environ.setdefault("MUJOCO_GL",
                                    "glfw" if os.environ.get("DISPLAY") else "osmesa")
    if backend == "osmesa" and ctypes.util.find_library("OSMesa") is None:
        raise PolishError("no headless renderer: OSMesa is not installed (Debian/Ubuntu: "
                          "apt-get install libosmesa6), or set MUJOCO_GL=egl on a machine with "
                          "a GPU")
    return backend


class TrackingCamera:
    """The env's offscreen camera, following the agent with the env's own camera settings.

    gymnasium's MuJoCo renderer applies each env's default camera config (distance, elevation,
    ``trackbodyid``) but renders with a free camera (``camera_id=-1`` resets the type each
    frame), so the view stays where the episode began and a hopping agent leaves it within
    seconds. Here the camera is a tracking one, on the config's ``trackbodyid`` or, where the
    env names none (Ant, HalfCheetah, Swimmer), the root body, as rl-zoo3's and CleanRL's
    videos show them."""

    def __init__(self, env):
        import mujoco

        renderer = env.unwrapped.mujoco_renderer
        self.viewer = renderer._get_viewer(render_mode="rgb_array")  # applies the env's config
        config = renderer.default_cam_config or {}
        self.body = int(config.get("trackbodyid", 1)) or 1  # 0 is the world: follow the root
        self.viewer.cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        self.viewer.cam.trackbodyid = self.body

    def frame(self) -> np.ndarray:
        # (several envs in one process each have a GL context: this one must be current)
        self.viewer.make_context_current()
        # no camera_id: the viewer keeps the tracking camera set above
        return self.viewer.render(render_mode="rgb_array")


def record_episode(policy, env_id: str, out: str | os.PathLike, max_episode_steps: int,
                   seed: int = 0, stride: int = 4, size: int = 480,
                   deterministic: bool = True) -> dict:
    """Render one episode of ``policy`` (a ``Policy``) from ``reset(seed)``; every ``stride``-th
    step becomes a frame. Returns the episode's return, length, frame count and timing."""
    out = Path(out)
    if out.suffix.lower() not in FORMATS:
        raise PolishError(f"--video {out}: the file must end in {' or '.join(FORMATS)}")
    if stride < 1:
        raise PolishError(f"--video-stride = {stride}: must be >= 1")
    if size < 16:
        raise PolishError(f"--video-size = {size}: must be >= 16 pixels")
    from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
    from polish_dist.algorithm.rollout import policy_steps

    # The same env class, reset and actions as an evaluation: the video's episode is the
    # evaluation's episode of this seed, return for return.
    env = SnapshotEnv(env_id, {"render_mode": "rgb_array", "width": size, "height": size},
                      max_episode_steps)
    fast = policy.numpy()
    rng = None if deterministic else np.random.default_rng(seed)
    began = time.perf_counter()
    obs = env.reset(seed=seed)
    try:
        camera = TrackingCamera(env)
        frames = [camera.frame()]
    except Exception as exc:  # the GL backend failed to start
        env.close()
        raise PolishError(f"rendering failed ({os.environ.get('MUJOCO_GL')}): "
                          f"{type(exc).__name__}: {first_line(exc)}") from None
    total, steps = 0.0, 0
    for _, _, _, r in policy_steps(env, fast, obs, max_episode_steps, rng):
        total += r.reward
        steps += 1
        if steps % stride == 0 or r.terminated or r.truncated:
            frames.append(camera.frame())
    dt = env.unwrapped.dt
    env.close()
    fps = max(1, round(1.0 / (dt * stride)))
    out.parent.mkdir(parents=True, exist_ok=True)
    _write(frames, out, fps)
    return {"return": total, "steps": steps, "frames": len(frames), "fps": fps,
            "seconds": time.perf_counter() - began, "path": str(out)}


def _write(frames: list[np.ndarray], out: Path, fps: int) -> None:
    if out.suffix.lower() == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(out, save_all=True, append_images=images[1:],
                       duration=int(1000 / fps), loop=0)
        return
    import imageio.v2 as imageio

    with imageio.get_writer(out, fps=fps, codec="libx264", quality=7,
                            macro_block_size=8) as writer:
        for f in frames:
            writer.append_data(f)
