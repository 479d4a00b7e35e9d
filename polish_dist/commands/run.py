"""``polish-dist run``: train with POLISH on Ray (a local instance, or a cluster's)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from polish_dist import metric_keys as mk
from polish_dist.commands.flags import add_set_flag, config_field


# The run command's own flags: each sets one config key, with that key's type and default.
RUN_FLAGS = {"env": "env.id", "workers": "run.workers", "iterations": "algo.iterations",
             "segment_length": "algo.segment_length", "seed": "run.seed",
             "logdir": "run.logdir", "init": "policy.init", "address": "run.address"}


def add_run_flags(parser: argparse.ArgumentParser) -> None:
    for flag, key in RUN_FLAGS.items():
        kind, default = config_field(key)
        parser.add_argument(f"--{flag.replace('_', '-')}", type=kind, metavar=key.upper(),
                            help=f"sets {key} (built-in default: {default})")


def run_overrides(args) -> list:
    """``--set`` overrides first, then the dedicated flags (which win), as typed pairs."""
    out = list(args.set or [])
    out += [(key, getattr(args, flag)) for flag, key in RUN_FLAGS.items()
            if getattr(args, flag, None) is not None]
    return out


def cmd_run(args) -> int:
    from polish_dist.api import train
    from polish_dist.run_dir import plan_run

    plan = plan_run(args.config, run_overrides(args), resume=args.resume,
                    overwrite=args.overwrite)
    config = plan.config
    if args.config is None and not args.resume:
        print("polish-dist: no --config given: running the built-in defaults (the paper's "
              f"Hopper-v5 scale, {config.algo.iterations} iterations); configs/smoke.yaml "
              "is a one-minute run")
    try:
        result = train(plan, ray_output=args.ray_output)
    except KeyboardInterrupt:
        _say_how_to_resume(plan.logdir)
        raise
    final = result.final
    if final:
        print(f"final: iteration {final['iteration']}, eval return "
              f"{final.get(mk.EVAL_RETURN_MEAN, float('nan')):.2f} ± "
              f"{final.get(mk.EVAL_RETURN_STD, float('nan')):.2f} over {config.eval.episodes} "
              f"episodes of T = {config.env.max_episode_steps} steps, wall-clock "
              f"{final.get(mk.TIME_WALL_CLOCK_S, 0):.1f}s")
    if result.checkpoint:
        print(f"checkpoint: {result.checkpoint}")
    return 0


def _say_how_to_resume(logdir: Path) -> None:
    from polish_dist.checkpoint import latest_checkpoint

    ckpt = latest_checkpoint(logdir / "checkpoints")
    if ckpt is None:
        print(f"polish-dist: interrupted before the first checkpoint; nothing in {logdir} to "
              "resume", file=sys.stderr)
    else:
        print(f"polish-dist: interrupted; the latest checkpoint is {ckpt}. Continue with:\n"
              f"  polish-dist run --logdir {logdir} --resume", file=sys.stderr)


def register(sub) -> None:
    """Add ``run`` to the subcommands."""
    run = sub.add_parser("run", help="train with POLISH on Ray",
                         description="Train with POLISH. Any config value can be set with "
                         "--set section.key=value (e.g. --set search.simulations=16).")
    run.add_argument("--config", help="a YAML config (default: the built-in defaults; with "
                     "--resume, the run's own)")
    add_run_flags(run)
    add_set_flag(run)
    run.add_argument("--resume", action="store_true",
                     help="continue the run in --logdir from its latest checkpoint")
    run.add_argument("--overwrite", action="store_true",
                     help="replace a run already in --logdir")
    run.add_argument("--ray-output", action="store_true",
                     help="show Ray's own messages among the run's lines (by default they go "
                     "to <logdir>/ray.log)")
    run.set_defaults(func=cmd_run)
