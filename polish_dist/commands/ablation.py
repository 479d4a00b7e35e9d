"""``polish-dist ablation``: variants of the search or the learning step, without Ray."""

from __future__ import annotations

import argparse
from pathlib import Path

from polish_dist.commands.flags import add_set_flag


def cmd_ablation(args) -> int:
    import yaml

    from polish_dist.config import load_config
    from polish_dist.errors import ConfigError
    from polish_dist.studies import ablation

    try:
        spec = yaml.safe_load(Path(args.variants).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"--variants {args.variants}: {exc}") from None
    variants = spec.get("variants") if isinstance(spec, dict) else None
    if not isinstance(variants, dict) or not variants:
        raise ConfigError(f"--variants {args.variants}: expected a mapping 'variants: "
                          "{name: [section.key=value, ...]}'")
    if args.only:
        unknown = [v for v in args.only if v not in variants]
        if unknown:
            raise ConfigError(f"--only {unknown[0]!r}: not a variant in {args.variants} "
                              f"(known: {', '.join(variants)})")
        variants = {k: v for k, v in variants.items() if k in args.only}
    overrides = list(spec.get("base", []) or []) + list(args.set or [])
    if args.init:
        overrides.append(f"policy.init={args.init}")
    base = load_config(args.config, overrides)
    for name, v in variants.items():  # every variant must be a valid config before anything runs
        ablation.variant_config(base, v)
    out = Path(args.out)
    if args.kind == "search":
        if not base.policy.init:
            raise ConfigError("ablation search: --init (the policy to search with) is required")
        rows = ablation.search_ablation(base, base.policy.init, variants, args.t, args.seeds,
                                        args.trajectories, out, args.processes)
        print(ablation.format_table(rows, ["variant", "t", "segments", "over_mean_action_pct",
                                           "over_mean_action_pct_seed_std",
                                           "ahead_of_mean_action", "segment_advantage",
                                           "segments_better", "over_sampled_pct", "kl"]))
    elif args.kind == "step":
        rows = ablation.step_ablation(base, variants, args.seeds, out, args.processes)
        print(ablation.format_table(rows, ["variant", "initial", "change", "change_std", "worst",
                                           "kl_old", "mean_shift_std", "target_shift_std",
                                           "policy_std"]))
    else:
        rows = ablation.learning_ablation(base, variants, args.seeds, out, args.processes)
        print(ablation.format_table(rows, ["variant", "seeds", "initial", "final_change",
                                           "final_change_std", "final_change_pct",
                                           "seeds_above_start", "worst_seed_change", "worst_dip",
                                           "search_over_mean_action_pct"]))
    print(f"wrote {out}")
    return 0


def register(sub) -> None:
    """Add ``ablation`` to the subcommands."""
    ab = sub.add_parser(
        "ablation", help="compare variants of the search or the learning step, without Ray",
        description="Each variant (a list of config overrides in the --variants YAML file) on "
        "the same start states, seeds and evaluation episodes. search: the search alone from "
        "--init against the policy's mean action and sampled actions (Hopper, t=32, 2 "
        "trajectories: ~1 min per variant and seed on 2 cores). step: one training step per "
        "variant on one shared iteration of search data per seed (~1 min per seed for the "
        "data, seconds per variant). runs: whole runs per variant and seed (~45 s per Hopper "
        "iteration on one core).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ab.add_argument("kind", choices=["search", "step", "runs"], help="what to compare")
    ab.add_argument("--variants", required=True,
                    help="YAML file: 'variants: {name: [section.key=value, ...]}', optional "
                    "'base: [...]' applied to all")
    ab.add_argument("--only", nargs="+", help="run only these variants of the file")
    ab.add_argument("--config", help="base config (default: the built-in defaults)")
    ab.add_argument("--init", help="initial policy: an SB3 PPO .zip")
    add_set_flag(ab)
    ab.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4],
                    help="seeds (start states, search and training randomness)")
    ab.add_argument("--t", type=int, nargs="+", default=[32], help="search: segment lengths")
    ab.add_argument("--trajectories", type=int, default=2,
                    help="search: policy rollouts per seed whose states are searched")
    ab.add_argument("--processes", type=int, default=2, help="worker processes")
    ab.add_argument("--out", required=True, help="directory for the per-run rows and tables")
    ab.set_defaults(func=cmd_ablation)
