"""``polish-dist figure 2`` and ``figure 3``: the paper's figures, runs and plots."""

from __future__ import annotations

import argparse
from pathlib import Path

from polish_dist.commands.flags import add_set_flag, default_config


def _init_map(envs: list[str], inits: list[str]) -> dict[str, str]:
    from polish_dist.errors import ConfigError

    if len(inits) != len(envs):
        raise ConfigError(f"--init: give one initial policy per --env ({len(envs)}), got "
                          f"{len(inits)}")
    return dict(zip(envs, inits))


def cmd_figure2(args) -> int:
    from polish_dist.errors import PolishError
    from polish_dist.studies.figure2 import Figure2Spec, run_figure2

    configs = dict(zip(args.env, args.config)) if args.config else {
        e: default_config(e) for e in args.env}
    inits = {} if args.reuse_only and not args.init else _init_map(args.env, args.init or [])
    spec = Figure2Spec(envs=args.env, inits=inits, out=Path(args.out),
                       seeds=args.seeds, configs=configs, overrides=list(args.set or []),
                       methods=args.methods, ppo_envs=args.ppo_envs, reuse_only=args.reuse_only,
                       baseline_seeds=args.baseline_seeds)
    if args.ppo_small:
        spec.ppo_small = list(args.ppo_small)
    if args.fresh_episodes or args.fresh_seed is not None:
        from polish_dist.studies.fresh import DEFAULT_SEED, FreshSpec

        if not args.fresh_episodes:
            raise PolishError(f"--fresh-seed {args.fresh_seed} without --fresh-episodes: "
                              "give how many fresh episodes")
        spec.fresh = FreshSpec(args.fresh_episodes, DEFAULT_SEED if args.fresh_seed is None
                               else args.fresh_seed)
    result = run_figure2(spec)
    print(result["table"])
    if "fresh" in result:
        print(result["fresh"])
    print(f"wrote {result['png']} and {result['csv']}")
    return 0


def cmd_figure3(args) -> int:
    from polish_dist.config import load_config
    from polish_dist.studies.figure3 import run_figure3

    config = load_config(args.config or default_config(args.env),
                         list(args.set or []) + [f"run.workers={args.workers}"]
                         + ([f"run.address={args.address}"] if args.address else []))
    result = run_figure3(config, args.init, Path(args.out), t_values=args.t,
                         trajectories=args.trajectories, seeds=args.seeds)
    print(result["table"])
    print(f"wrote {result['png']} and {result['csv']}")
    return 0


def register(sub) -> None:
    """Add ``figure`` and its figures to the subcommands."""
    exp = sub.add_parser("figure", help="reproduce the paper's figures (runs and plots)")
    exp_sub = exp.add_subparsers(dest="figure", required=True)
    f2 = exp_sub.add_parser("2", help="return vs wall-clock / iterations: POLISH, BC, DAgger, PPO",
        description='Figure 2: POLISH (t=32), behavioural cloning (t=T), DAgger (t=1, aggregated) and PPO from the same initial policy. On 2 cores, about 45 s per Hopper-v5 iteration with 2 rollouts: 30 iterations x 11 runs is about 4 h per env. Finished runs are read, not rerun.',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    f2.add_argument("--env", nargs="+", required=True, help="env id(s), one row of panels each")
    f2.add_argument("--init", nargs="+", help="initial policy .zip per env (not needed with "
                    "--reuse-only)")
    f2.add_argument("--config", nargs="+", help="base config per env (default: configs/<env>.yaml)")
    f2.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4],
                    help="run seeds for POLISH (the baselines use the first --baseline-seeds)")
    f2.add_argument("--baseline-seeds", type=int, default=3,
                    help="how many of --seeds BC, DAgger and PPO run")
    f2.add_argument("--methods", nargs="+", default=["polish", "bc", "dagger", "noise",
                                                      "ppo_steps", "ppo"],
                    help="methods to run or read (ppo: PPO for POLISH's wall-clock; ppo_steps: "
                    "for POLISH's real env steps, rollouts and validation; ppo_gated: the same "
                    "under POLISH's validation gate on every update; ppo_small: the same with "
                    "--ppo-small's smaller step; noise: the mean "
                    "action's segments with Gaussian targets the size of POLISH's shift, no "
                    "search; flip: POLISH with the search's offsets negated; dagger_noise, dagger_flip: "
                    "the same two controls of DAgger (t=1), the noise the size of DAgger's "
                    "shift; polish_t4, polish_t8, polish_t16: POLISH with segments of that length, "
                    "and polish_t4_noise, polish_t4_flip, ...: its two controls; "
                    "polish_unvalidated: every update kept; hybrid: train.ppo_coef=1)",
                    choices=["polish", "bc", "dagger", "polish_t4", "polish_t8", "polish_t16",
                             "polish_t4_noise", "polish_t8_noise", "polish_t16_noise",
                             "polish_t4_flip", "polish_t8_flip", "polish_t16_flip",
                             "noise", "flip", "dagger_noise",
                             "dagger_flip", "polish_unvalidated", "hybrid",
                             "ppo_steps", "ppo_gated", "ppo_small", "ppo"])
    f2.add_argument("--ppo-small", nargs="+", metavar="NAME=VALUE",
                    help="ppo_small's hyperparameters (default: the sweep's choice, "
                    "studies/figure2.PPO_SMALL)")
    f2.add_argument("--ppo-envs", type=int, default=2,
                    help="PPO's parallel envs (use the cores POLISH's workers use)")
    add_set_flag(f2)
    f2.add_argument("--out", required=True, help="directory for the runs, PNG, CSV and table")
    f2.add_argument("--reuse-only", action="store_true",
                    help="run nothing: the figure and tables of every finished run under --out "
                    "for the envs (any method and seed)")
    f2.add_argument("--fresh-episodes", type=int, default=0,
                    help="also run the start and every finished run's final on this many "
                    "fresh episodes, paired by reset seed (figure2_fresh.md; each policy's "
                    "returns kept beside its run and read back)")
    f2.add_argument("--fresh-seed", type=int,
                    help="the fresh episodes' first reset seed (default: 6000000, apart from "
                    "the evaluation's and the validation's)")
    f2.set_defaults(func=cmd_figure2)
    f3 = exp_sub.add_parser("3", help="search improvement and KL against t, from one policy",
        description="Figure 3a/3b: the search's return over the policy's (mean action and sampled) and the KL, against t. On 2 cores, about 1 min per t and seed with 2 Hopper-v5 rollouts.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    f3.add_argument("--env", required=True, help="gymnasium MuJoCo env id")
    f3.add_argument("--init", required=True, help="the policy (.zip)")
    f3.add_argument("--config", help="base config (default: configs/<env>.yaml)")
    f3.add_argument("--t", type=int, nargs="+", default=[1, 4, 32, 256, 1000],
                    help="segment lengths")
    f3.add_argument("--trajectories", type=int, default=2, help="policy rollouts per seed")
    f3.add_argument("--seeds", type=int, nargs="+", default=[0, 1],
                    help="seeds of the rollouts and searches")
    f3.add_argument("--workers", type=int, default=2, help="MCTS worker actors")
    f3.add_argument("--address", help="Ray cluster address (default: a local instance)")
    add_set_flag(f3)
    f3.add_argument("--out", required=True, help="directory for the PNG, CSV and table")
    f3.set_defaults(func=cmd_figure3)
