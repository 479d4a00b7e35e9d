"""``polish-dist eval`` and ``export``: what is done with a trained policy."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from polish_dist.errors import PolishError


def cmd_eval(args) -> int:
    if args.video:
        from polish_dist.video import FORMATS, choose_backend

        if Path(args.video).suffix.lower() not in FORMATS:
            raise PolishError(f"--video {args.video}: the file must end in "
                              f"{' or '.join(FORMATS)}")
        choose_backend()  # before anything imports mujoco
    if args.returns and Path(args.returns).exists():  # (refused before any episode is run)
        raise PolishError(f"--returns {args.returns}: the file exists; give a new path")
    from polish_dist.api import describe_policy_source, evaluate_episodes, evaluation_horizon

    import warnings

    source = describe_policy_source(args.checkpoint)  # names a damaged checkpoint passed over
    with warnings.catch_warnings():  # ... which the source line says once
        warnings.simplefilter("ignore", UserWarning)
        horizon = evaluation_horizon(args.checkpoint, args.max_episode_steps, args.env)
        runs = evaluate_episodes(args.checkpoint, episodes=args.episodes, env_id=args.env,
                                 seed=args.seed, deterministic=not args.stochastic,
                                 max_episode_steps=horizon, candidate=args.candidate)
    returns = [r for r, _ in runs]
    mean, std = float(np.mean(returns)), float(np.std(returns))
    how = "sampled actions" if args.stochastic else "mean action"
    if args.candidate:
        source += ", its last fit (candidate.pt)"
    print(f"{source}: return {mean:.2f} ± {std:.2f} over {args.episodes} episodes "
          f"(T = {horizon} steps, {how}, seeds {args.seed}..{args.seed + args.episodes - 1})")
    if args.returns:
        from polish_dist.studies.fresh import write_returns

        write_returns(Path(args.returns), {
            "policy": str(args.checkpoint), "candidate": args.candidate, "env": args.env,
            "T": horizon,
            "actions": how, "seeds_from": args.seed, "episodes": args.episodes,
            "returns": [float(r) for r in returns],
            "lengths": [int(n) for _, n in runs]})  # (shorter than T: the env terminated it)
        print(f"wrote each episode's return to {args.returns}")
    if args.video:
        from polish_dist.api import load_policy
        from polish_dist.video import record_episode

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            policy = load_policy(args.checkpoint, args.candidate)
        v = record_episode(policy, args.env or policy.env_id, args.video, horizon,
                           seed=args.seed, stride=args.video_stride, size=args.video_size,
                           deterministic=not args.stochastic)
        print(f"video: {v['path']} ({v['frames']} frames at {v['fps']} fps, episode seed "
              f"{args.seed}: return {v['return']:.2f} in {v['steps']} steps; rendered in "
              f"{v['seconds']:.0f}s)")
    return 0


def cmd_export(args) -> int:
    from polish_dist.api import checkpoint_config, describe_policy_source, load_policy
    from polish_dist.export import export_zoo

    policy = load_policy(args.policy)
    if args.env:
        policy.env_id = args.env
    config = checkpoint_config(Path(args.policy)) or {}
    env_kwargs = (config.get("env") or {}).get("kwargs") or None
    exp_dir = export_zoo(policy, args.zoo, source=describe_policy_source(args.policy),
                         env_kwargs=env_kwargs, exp_id=args.exp_id)
    exp_id = exp_dir.name.rsplit("_", 1)[1]
    print(f"wrote {exp_dir} (rl-zoo3 layout). Watch it with:\n"
          f"  python -m rl_zoo3.enjoy --algo ppo --env {policy.env_id} -f {args.zoo} "
          f"--exp-id {exp_id}")
    return 0


def register(sub) -> None:
    """Add ``eval`` and ``export`` to the subcommands."""
    ev = sub.add_parser("eval", help="evaluate a checkpoint",
        description="Evaluate a policy's mean action (or sampled actions). About 1.5 s per 1000-step Hopper episode on this machine's cores.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ev.add_argument("checkpoint", help="a run directory, a checkpoint directory or an SB3 .zip")
    ev.add_argument("--episodes", type=int, default=10, help="episodes to average")
    ev.add_argument("--env", help="env id (default: the one the policy was trained on)")
    ev.add_argument("--seed", type=int, default=0,
                    help="episode e starts from reset(seed + e)")
    ev.add_argument("--stochastic", action="store_true",
                    help="sample actions instead of taking the mean")
    ev.add_argument("--candidate", action="store_true",
                    help="evaluate the checkpoint's last fit (the residual learner's "
                    "candidate.pt, kept even where validation undid it) instead of its "
                    "policy in use")
    ev.add_argument("--video", metavar="FILE.mp4|FILE.gif",
                    help="also render the episode of --seed to this file (headless: OSMesa, "
                    "about 30 s for 1000 Hopper steps)")
    ev.add_argument("--video-stride", type=int, default=4,
                    help="render every N-th step (the video still plays at real time)")
    ev.add_argument("--video-size", type=int, default=480, help="frame width and height")
    ev.add_argument("--max-episode-steps", type=int,
                    help="episode horizon T (default: the run's own T for a run or checkpoint, "
                    "else the env's)")
    ev.add_argument("--returns", metavar="FILE.json",
                    help="also write each episode's return (episode e from reset(seed + e)), "
                    "to pair two policies by reset; an existing file is refused")
    ev.set_defaults(func=cmd_eval)

    exp_ = sub.add_parser("export", help="write a policy in rl-baselines3-zoo's layout",
                          description="Write a run's (or checkpoint's, or .zip's) policy as an "
                          "rl-zoo3 experiment folder, so rl_zoo3.enjoy and record_video open it.",
                          formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    exp_.add_argument("policy", help="a run directory, a checkpoint directory or an SB3 .zip")
    exp_.add_argument("--zoo", required=True, metavar="DIR",
                      help="rl-zoo3 log folder (the -f of rl_zoo3.enjoy)")
    exp_.add_argument("--env", help="env id, for an SB3 .zip that doesn't record one")
    exp_.add_argument("--exp-id", type=int,
                      help="experiment number (default: one more than the highest there)")
    exp_.set_defaults(func=cmd_export)
