"""The ``polish-dist`` command line. Each subcommand is a thin layer over the Python API."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from polish_dist import metric_keys as mk
from polish_dist.errors import PolishError


# ---------------------------------------------------------------------- run / eval
# The run command's own flags: each sets one config key, with that key's type and default.
RUN_FLAGS = {"env": "env.id", "workers": "run.workers", "iterations": "algo.iterations",
             "segment_length": "algo.segment_length", "seed": "run.seed",
             "logdir": "run.logdir", "init": "policy.init", "address": "run.address"}


def _field(dotted: str):
    import dataclasses
    import typing

    from polish_dist.config import Config

    section, key = dotted.split(".")
    cls = typing.get_type_hints(Config)[section]
    (f,) = [f for f in dataclasses.fields(cls) if f.name == key]
    hint = typing.get_type_hints(cls)[key]
    kind = next((t for t in (int, float, str) if t is hint or t in typing.get_args(hint)), str)
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    return kind, default


def _bool(text: str) -> bool:
    if text.lower() in ("true", "yes", "1", "on"):
        return True
    if text.lower() in ("false", "no", "0", "off"):
        return False
    raise argparse.ArgumentTypeError(f"{text!r}: expected true or false")


def add_section_flags(parser: argparse.ArgumentParser, section: str,
                      defaults: dict | None = None) -> None:
    """A ``--name`` flag for every key of a config section, generated from its fields (so a
    study's flags never drift from the config), plus ``--config`` and ``--set``; each flag
    sets ``section.name``. ``defaults``: the study's own starting values where they differ
    from the config's, shown in the help."""
    import dataclasses
    import typing

    from polish_dist.config import Config

    cls = typing.get_type_hints(Config)[section]
    hints = typing.get_type_hints(cls)
    # (SUPPRESS: absent unless given, so the help shows no "default: None")
    parser.add_argument("--config", default=argparse.SUPPRESS,
                        help=f"a YAML config whose {section} section the study starts from")
    parser.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                        default=argparse.SUPPRESS, help="override a config value (repeatable)")
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        kind = _bool if hint is bool else next(
            (t for t in (int, float, str) if t is hint or t in typing.get_args(hint)), str)
        default = (defaults or {}).get(f.name, f.default)
        parser.add_argument(f"--{f.name.replace('_', '-')}", type=kind,
                            default=argparse.SUPPRESS, dest=f"{section}__{f.name}", metavar=f.name.upper(),
                            help=f"sets {section}.{f.name} (here: {default})")


def section_overrides(args, section: str, defaults: dict | None = None) -> list:
    """The study's defaults, then ``--set``, then the generated flags (which win), as
    overrides for ``load_config``."""
    out = [(f"{section}.{k}", v) for k, v in (defaults or {}).items()]
    out += list(getattr(args, "set", None) or [])
    prefix = f"{section}__"
    out += [(f"{section}.{name[len(prefix):]}", value) for name, value in vars(args).items()
            if name.startswith(prefix) and value is not None]
    return out


def add_run_flags(parser: argparse.ArgumentParser) -> None:
    for flag, key in RUN_FLAGS.items():
        kind, default = _field(key)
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


def cmd_eval(args) -> int:
    if args.video:
        from polish_dist.video import FORMATS, choose_backend

        if Path(args.video).suffix.lower() not in FORMATS:
            raise PolishError(f"--video {args.video}: the file must end in "
                              f"{' or '.join(FORMATS)}")
        choose_backend()  # before anything imports mujoco
    from polish_dist.api import evaluate

    from polish_dist.api import describe_policy_source, evaluation_horizon

    import warnings

    source = describe_policy_source(args.checkpoint)  # names a damaged checkpoint passed over
    with warnings.catch_warnings():  # ... which the source line says once
        warnings.simplefilter("ignore", UserWarning)
        horizon = evaluation_horizon(args.checkpoint, args.max_episode_steps, args.env)
        mean, std, _ = evaluate(args.checkpoint, episodes=args.episodes, env_id=args.env,
                                seed=args.seed, deterministic=not args.stochastic,
                                max_episode_steps=horizon)
    how = "sampled actions" if args.stochastic else "mean action"
    print(f"{source}: return {mean:.2f} ± {std:.2f} over {args.episodes} episodes "
          f"(T = {horizon} steps, {how}, seeds {args.seed}..{args.seed + args.episodes - 1})")
    if args.video:
        from polish_dist.api import load_policy
        from polish_dist.video import record_episode

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            policy = load_policy(args.checkpoint)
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


# ---------------------------------------------------------------------- baselines, figures
def cmd_pretrain(args) -> int:
    from polish_dist.studies.ppo import pretrain

    pretrain(args.env, args.out, iterations=args.iterations, n_steps=args.n_steps,
             seed=args.seed, normalize=not args.no_normalize,
             max_episode_steps=args.max_episode_steps)
    return 0


def cmd_ppo(args) -> int:
    from polish_dist.studies.ppo import GateSpec, continue_ppo, parse_ppo_kwargs

    gate = None
    if args.gate_episodes:
        gate = GateSpec(args.gate_episodes, z=args.gate_z, every=args.gate_every)
    continue_ppo(args.init, args.env, args.logdir, seconds=args.seconds,
                 timesteps=args.timesteps, n_envs=args.envs, eval_every=args.eval_every,
                 eval_episodes=args.eval_episodes, seed=args.seed,
                 ppo_kwargs=parse_ppo_kwargs(args.ppo_set), gate=gate)
    return 0


def _init_map(envs: list[str], inits: list[str]) -> dict[str, str]:
    from polish_dist.errors import ConfigError

    if len(inits) != len(envs):
        raise ConfigError(f"--init: give one initial policy per --env ({len(envs)}), got "
                          f"{len(inits)}")
    return dict(zip(envs, inits))


def _default_config(env_id: str) -> str:
    name = env_id.split("-")[0].lower()
    return str(Path("configs") / f"{name}.yaml")


def cmd_figure2(args) -> int:
    from polish_dist.studies.figure2 import Figure2Spec, run_figure2

    configs = dict(zip(args.env, args.config)) if args.config else {
        e: _default_config(e) for e in args.env}
    inits = {} if args.reuse_only and not args.init else _init_map(args.env, args.init or [])
    spec = Figure2Spec(envs=args.env, inits=inits, out=Path(args.out),
                       seeds=args.seeds, configs=configs, overrides=list(args.set or []),
                       methods=args.methods, ppo_envs=args.ppo_envs, reuse_only=args.reuse_only,
                       baseline_seeds=args.baseline_seeds)
    if args.ppo_small:
        spec.ppo_small = list(args.ppo_small)
    result = run_figure2(spec)
    print(result["table"])
    print(f"wrote {result['png']} and {result['csv']}")
    return 0


def cmd_figure3(args) -> int:
    from polish_dist.config import load_config
    from polish_dist.studies.figure3 import run_figure3

    config = load_config(args.config or _default_config(args.env),
                         list(args.set or []) + [f"run.workers={args.workers}"]
                         + ([f"run.address={args.address}"] if args.address else []))
    result = run_figure3(config, args.init, Path(args.out), t_values=args.t,
                         trajectories=args.trajectories, seeds=args.seeds)
    print(result["table"])
    print(f"wrote {result['png']} and {result['csv']}")
    return 0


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


# ---------------------------------------------------------------------- bench
def cmd_bench_search(args) -> int:
    from polish_dist.studies.bench_search import bench_search, format_result, write_json
    from polish_dist.algorithm.policy import Policy

    from polish_dist.config import load_config

    policy = Policy.load_sb3(args.policy) if args.policy else None
    settings = load_config(getattr(args, "config", None),
                           section_overrides(args, "search")).search
    results = []
    for env_id in args.env:
        r = bench_search(env_id, policy, settings, segment_length=args.segment_length,
                         segments=args.segments, rounds=args.rounds, seed=args.seed,
                         fast_path=not args.generic, use_native=not args.python,
                         plain_rollouts=args.plain_rollouts)
        print(format_result(r), flush=True)
        results.append(r)
    if args.json:
        write_json(results, args.json)
        print(f"wrote {args.json}")
    return 0


def _study_config(command: str, args):
    """A study's config and initial policy from --config/--env/--set/--init (each bench command
    that starts from one policy reads them the same way)."""
    from polish_dist.config import load_config

    if args.config is None and args.env is None:
        raise PolishError(f"{command}: give --config or --env")
    overrides = list(args.set or []) + ([("env.id", args.env)] if args.env else [])
    config = load_config(args.config or _default_config(args.env), overrides)
    init = args.init or config.policy.init
    if not init:
        raise PolishError(f"{command}: no policy: give --init or set policy.init")
    return config, init


def _check_counts(command: str, args, least: dict) -> None:
    """Each --flag at least its bound, in one line naming the flag and its value."""
    for flag, bound in least.items():
        if getattr(args, flag) < bound:
            raise PolishError(f"{command}: --{flag.replace('_', '-')} = {getattr(args, flag)}: "
                              f"must be >= {bound}")


def cmd_bench_expert(args) -> int:
    from polish_dist.studies.bench_expert import bench_expert, comparison_table, read_summaries

    if args.table:
        from polish_dist.studies.bench_learnability import learnability_table

        learn = [Path(p) / "learnability.json" for p in args.table]
        if all(f.is_file() for f in learn):  # directories of --learnability measurements
            print(learnability_table([json.loads(f.read_text()) for f in learn]), end="")
            return 0
        print(comparison_table(read_summaries(args.table)), end="")
        return 0
    if args.out is None:
        raise PolishError("bench expert: give --out (or --table to compare measured settings)")
    if args.perturb < 0:
        raise PolishError(f"bench expert: --perturb = {args.perturb}: must be >= 0")

    config, init = _study_config("bench expert", args)
    if args.segment_length is not None:
        config = config.replace(**{"algo.segment_length": args.segment_length})
    _check_counts("bench expert", args, {"episodes": 0, "starts": 0, "rollouts": 1, "jobs": 1,
                                         "learnability": 0, "expert_seeds": 2,
                                         "denoised_episodes": 0, "distill_episodes": 0,
                                         "dagger_rounds": 0, "dagger_episodes": 1,
                                         "student_episodes": 1, "epochs": 1})
    if args.learnability or args.denoised_episodes or args.distill_episodes:
        from polish_dist.studies.bench_learnability import bench_learnability

        result = bench_learnability(
            config, init, Path(args.out), states=args.learnability, seeds=args.expert_seeds,
            rollouts=args.rollouts, denoised_episodes=args.denoised_episodes,
            distill_episodes=args.distill_episodes, dagger_rounds=args.dagger_rounds,
            dagger_episodes=args.dagger_episodes, eval_episodes=args.student_episodes,
            epochs=args.epochs, perturb=args.perturb, jobs=args.jobs)
        print(result["table"])
        print(f"wrote {result['out']}/learnability.json and learnability.md")
        if not (args.episodes or args.starts):
            return 0
    result = bench_expert(config, init, Path(args.out), episodes=args.episodes,
                          starts=args.starts, t_values=args.t, rollouts=args.rollouts,
                          jobs=args.jobs)
    print(result["table"])
    print(f"wrote {result['out']}/expert.json, expert.md and the CSVs")
    return 0


def cmd_bench_step(args) -> int:
    from polish_dist.studies.step_size import step_study

    config, init = _study_config("bench step", args)
    _check_counts("bench step", args, {"draws": 1, "noise_draws": 0, "episodes": 2})
    bad = [s for s in args.scales if not s >= 0]
    if bad:
        raise PolishError(f"bench step: --scales {bad[0]}: scales must be >= 0")
    bad = [e for e in (args.epochs or []) if e < 1]
    if bad:
        raise PolishError(f"bench step: --epochs {bad[0]}: must be >= 1")
    result = step_study(config, init, Path(args.out), scales=args.scales, epochs=args.epochs,
                        draws=args.draws, noise_draws=args.noise_draws, episodes=args.episodes)
    print(result["table"], end="")
    print(f"wrote {args.out}/step.json, step.md and step.csv ({result['seconds']:.0f}s)")
    return 0


def cmd_bench_speedup(args) -> int:
    import json

    from polish_dist.config import load_config
    from polish_dist.studies.speedup import SEARCH_DEFAULTS, SpeedupSpec, run_speedup

    import yaml

    from polish_dist.errors import ConfigError

    if args.env_kwargs is None:
        env_kwargs = _full_length_kwargs(args.env)
        if env_kwargs:
            print(f"bench speedup: {args.env} with {env_kwargs} (full-length trajectories, so "
                  "every t has its start states; pass --env-kwargs '{}' for the env as it is)")
    else:
        env_kwargs = yaml.safe_load(args.env_kwargs) or {}
    if not isinstance(env_kwargs, dict):
        raise ConfigError(f"--env-kwargs {args.env_kwargs!r}: expected a mapping, e.g. "
                          "'{terminate_when_unhealthy: false}'")
    spec = SpeedupSpec(env=args.env, policy=args.policy, t_values=args.t, workers=args.workers,
                       env_kwargs=env_kwargs,
                       episode_steps=args.episode_steps, rollouts=args.trajectories,
                       search=load_config(getattr(args, "config", None), section_overrides(
                           args, "search", SEARCH_DEFAULTS)).search,
                       seed=args.seed, pipeline=[True, False] if args.pipeline == "both"
                       else [args.pipeline == "on"], modes=args.mode,
                       emulated_workers=args.emulated_workers, emulated_nodes=args.emulated_nodes,
                       emulate_scale=args.emulate_scale, model_workers=args.model_workers,
                       physics_step_s=args.physics_step_us * 1e-6 if args.physics_step_us
                       else None,
                       out=Path(args.out), address=args.address,
                       segment_batch=args.segment_batch,
                       validation_episodes=args.validation_episodes,
                       stream_interval_s=args.stream_interval_ms * 1e-3)
    result = run_speedup(spec)
    print(result["table"])
    if args.json:
        keys = ["mode", "env", "t", "workers", "datagen_s", "iteration_s", "ideal_s",
                "speedup_datagen", "speedup_iteration", "efficiency"]
        Path(args.json).write_text(json.dumps(
            [{k: r[k] for k in keys} | {"pipeline": r["pipeline"],
                                        "ray_overhead_share": r["ray_overhead_share"]}
             for r in result["rows"]], indent=1))
        print(f"wrote {args.json}")
    print(f"wrote {result['png']} and {Path(args.out) / 'speedup.md'}")
    return 0


def _segment_batch(text: str) -> int | None:
    if text == "auto":
        return None
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"--segment-batch {text!r}: expected auto or an "
                                         "integer >= 1")
    return int(text)


def _full_length_kwargs(env_id: str) -> dict:
    """``{terminate_when_unhealthy: False}`` for envs that take it (Hopper, Walker2d, Ant)."""
    from polish_dist.algorithm.envs.snapshot_env import make_gym_env

    try:
        make_gym_env(env_id, {"terminate_when_unhealthy": False}).close()
        return {"terminate_when_unhealthy": False}
    except PolishError:
        return {}


def cmd_bench_faults(args) -> int:
    from polish_dist.config import load_config
    from polish_dist.studies import faults

    config = load_config(args.config, args.set) if args.config else None
    if args.phases is not None:
        rows = faults.run_phase_faults(args.phases or None, args.roles or None, config)
        table = faults.format_phase_rows(rows)
        ok = all(r["killed"] and r["finished"] and r["same weights as undisturbed"]
                 for r in rows)
    elif args.random:
        rows = faults.run_random_faults(args.random, args.kills, args.seed, config)
        table = faults.format_random_rows(rows)
        ok = all(r["finished"] and r["same weights as undisturbed"] for r in rows)
    else:
        table, ok = faults.format_rows(faults.run_faults()), True
    print(table)
    if args.out:
        Path(args.out).write_text(table)
        print(f"wrote {args.out}")
    return 0 if ok else 1


def cmd_bench_soak(args) -> int:
    import json

    from polish_dist.studies.soak import SoakSpec, format_soak, run_soak

    result = run_soak(SoakSpec(workers=args.workers, nodes=args.nodes, minutes=args.minutes,
                               seed=args.seed, kills=args.kills, hangs=args.hangs,
                               node_removals=args.node_removals, iterations=args.iterations,
                               episode_steps=args.episode_steps, rollouts=args.rollouts,
                               segment_timeout_s=args.segment_timeout))
    table = format_soak(result)
    print(table)
    if args.out:
        Path(args.out).write_text(table)
        Path(args.out).with_suffix(".json").write_text(json.dumps(result, indent=1))
        print(f"wrote {args.out}")
    ok = result["finished"] and result["same_weights"] and \
        result["same_segments_every_iteration"]
    return 0 if ok else 1


def build_parser() -> argparse.ArgumentParser:
    from polish_dist.config import SchedulingConfig
    from polish_dist.distributed.callbacks import PHASES, ROLES

    parser = argparse.ArgumentParser(
        prog="polish-dist",
        description="POLISH (Policy Optimization by Local Improvement through Search) on Ray.")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="train with POLISH on Ray",
                         description="Train with POLISH. Any config value can be set with "
                         "--set section.key=value (e.g. --set search.simulations=16).")
    run.add_argument("--config", help="a YAML config (default: the built-in defaults; with "
                     "--resume, the run's own)")
    add_run_flags(run)
    run.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                     help="override a config value (repeatable)")
    run.add_argument("--resume", action="store_true",
                     help="continue the run in --logdir from its latest checkpoint")
    run.add_argument("--overwrite", action="store_true",
                     help="replace a run already in --logdir")
    run.add_argument("--ray-output", action="store_true",
                     help="show Ray's own messages among the run's lines (by default they go "
                     "to <logdir>/ray.log)")
    run.set_defaults(func=cmd_run)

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
    ev.add_argument("--video", metavar="FILE.mp4|FILE.gif",
                    help="also render the episode of --seed to this file (headless: OSMesa, "
                    "about 30 s for 1000 Hopper steps)")
    ev.add_argument("--video-stride", type=int, default=4,
                    help="render every N-th step (the video still plays at real time)")
    ev.add_argument("--video-size", type=int, default=480, help="frame width and height")
    ev.add_argument("--max-episode-steps", type=int,
                    help="episode horizon T (default: the run's own T for a run or checkpoint, "
                    "else the env's)")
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

    pre = sub.add_parser("pretrain", help="pretrain the initial policy with SB3 PPO",
        description='SB3 PPO from scratch, as the paper makes its initial policies. On 2 cores: about 25 min for 1000 iterations (2M steps) on Hopper-v5 or Walker2d-v5, twice that on Ant-v5.',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    pre.add_argument("--env", required=True, help="gymnasium MuJoCo env id")
    pre.add_argument("--out", required=True, help="directory for ppo.zip, its VecNormalize "
                     "statistics and TensorBoard logs")
    pre.add_argument("--iterations", type=int, default=1000,
                     help="PPO iterations (the paper: 1000)")
    pre.add_argument("--n-steps", type=int, default=2048, help="env steps per PPO iteration")
    pre.add_argument("--seed", type=int, default=0, help="PPO's seed")
    pre.add_argument("--max-episode-steps", type=int,
                     help="episode horizon (default: the env's own limit)")
    pre.add_argument("--no-normalize", action="store_true", help="no VecNormalize")
    pre.set_defaults(func=cmd_pretrain)

    ppo = sub.add_parser("ppo", help="the PPO baseline: continue PPO from an initial policy",
        description="PPO continued from an initial policy for a wall-clock and/or env-step budget; evaluations on the same episodes as POLISH's runs. Runs as long as its budget (plus about 1.5 s per evaluation).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ppo.add_argument("--init", required=True, help="an SB3 PPO .zip")
    ppo.add_argument("--env", required=True, help="gymnasium MuJoCo env id")
    ppo.add_argument("--logdir", required=True, help="metrics.jsonl, TensorBoard, final .zip")
    ppo.add_argument("--seconds", type=float, help="training wall-clock budget")
    ppo.add_argument("--timesteps", type=int, help="env-step budget")
    ppo.add_argument("--envs", type=int, default=1, help="parallel envs (subprocesses)")
    ppo.add_argument("--eval-every", type=int, default=1, help="evaluate every N updates")
    ppo.add_argument("--eval-episodes", type=int, default=10,
                     help="episodes per evaluation (the same start states as POLISH's)")
    ppo.add_argument("--seed", type=int, default=0, help="PPO's seed")
    ppo.add_argument("--ppo-set", action="append", metavar="NAME=VALUE",
                     help="a PPO hyperparameter to change (learning_rate, target_kl, "
                     "clip_range, n_epochs, batch_size, ent_coef; repeatable)")
    ppo.add_argument("--gate-episodes", type=int, default=0,
                     help="keep an update only if it beats the policy kept on this many fresh "
                     "paired validation episodes (POLISH's check; counted as real steps; 0: off)")
    ppo.add_argument("--gate-every", type=int, default=1, help="updates between checks")
    ppo.add_argument("--gate-z", type=float, default=1.0,
                     help="standard errors the mean difference must reach")
    ppo.set_defaults(func=cmd_ppo)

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
                    "search; polish_unvalidated: every update kept; hybrid: train.ppo_coef=1)",
                    choices=["polish", "bc", "dagger", "noise", "polish_unvalidated", "hybrid",
                             "ppo_steps", "ppo_gated", "ppo_small", "ppo"])
    f2.add_argument("--ppo-small", nargs="+", metavar="NAME=VALUE",
                    help="ppo_small's hyperparameters (default: the sweep's choice, "
                    "studies/figure2.PPO_SMALL)")
    f2.add_argument("--ppo-envs", type=int, default=2,
                    help="PPO's parallel envs (use the cores POLISH's workers use)")
    f2.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                    help="config override for every POLISH/BC/DAgger run (repeatable)")
    f2.add_argument("--out", required=True, help="directory for the runs, PNG, CSV and table")
    f2.add_argument("--reuse-only", action="store_true",
                    help="run nothing: the figure and tables of every finished run under --out "
                    "for the envs (any method and seed)")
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
    f3.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                    help="config override (repeatable)")
    f3.add_argument("--out", required=True, help="directory for the PNG, CSV and table")
    f3.set_defaults(func=cmd_figure3)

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
    ab.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                    help="override for every variant (repeatable)")
    ab.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4],
                    help="seeds (start states, search and training randomness)")
    ab.add_argument("--t", type=int, nargs="+", default=[32], help="search: segment lengths")
    ab.add_argument("--trajectories", type=int, default=2,
                    help="search: policy rollouts per seed whose states are searched")
    ab.add_argument("--processes", type=int, default=2, help="worker processes")
    ab.add_argument("--out", required=True, help="directory for the per-run rows and tables")
    ab.set_defaults(func=cmd_ablation)

    bench = sub.add_parser("bench", help="benchmarks that print their figures")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    bs = bench_sub.add_parser("search", help="search throughput vs the physics-only ceiling",
        description='Search throughput against the physics-only ceiling. About 30 s per env with the defaults.',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    bs.add_argument("--env", nargs="+", default=["Hopper-v5"], help="gymnasium env id(s)")
    bs.add_argument("--policy", help="an SB3 PPO .zip (default: a fresh network)")
    bs.add_argument("--segment-length", type=int, default=32, help="t: search steps per segment")
    bs.add_argument("--segments", type=int, default=2, help="segments per round")
    bs.add_argument("--rounds", type=int, default=3, help="rounds (the median is reported)")
    add_section_flags(bs, "search")
    bs.add_argument("--plain-rollouts", action="store_true",
                    help="run the rollout leaves one by one through env.step (the reference "
                         "loop) instead of in lockstep")
    bs.add_argument("--seed", type=int, default=0, help="seed of the start states and search")
    bs.add_argument("--generic", action="store_true",
                    help="use gymnasium's step per child instead of the batched fast path")
    bs.add_argument("--python", action="store_true",
                    help="run the search's Python loops even where its C kernel is built "
                         "(the same results, slower)")
    bs.add_argument("--json", help="write the figures as JSON here")
    bs.set_defaults(func=cmd_bench_search)

    be = bench_sub.add_parser("expert", help="the search expert against the policy's mean action",
        description="The search expert against the policy's mean action from the same states: whole episodes from reset seeds 3000000+ (return, falls, time and simulator steps per step), and segments from the policy's rollouts (seeds 4000000+) by return-to-go (the segment, then the mean action to T) and by segment reward, with 95%% confidence intervals. About 50 s per Hopper-v5 episode per job with the default expert (75 s on Walker2d-v5, 2 min on Ant-v5), plus 1-4 s per segment start.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    be.add_argument("--config", help="the run's config (default: configs/<env>.yaml)")
    be.add_argument("--env", help="gymnasium MuJoCo env id (sets env.id)")
    be.add_argument("--init", help="the policy (.zip; default: the config's policy.init)")
    be.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                    help="config override (repeatable), e.g. search.rollout_steps=0")
    be.add_argument("--segment-length", type=int,
                    help="t of the whole-episode expert (default: algo.segment_length)")
    be.add_argument("--episodes", type=int, default=10, help="whole episodes")
    be.add_argument("--starts", type=int, default=50, help="segment start states per t")
    be.add_argument("--t", type=int, nargs="+",
                    help="segment lengths of the segment comparison (default: the config's t)")
    be.add_argument("--rollouts", type=int, default=8,
                    help="policy rollouts the start states are drawn from")
    be.add_argument("--jobs", type=int, default=1, help="processes")
    be.add_argument("--out", help="directory for expert.json, expert.md, CSVs")
    lb = be.add_argument_group(
        "learnability", "how much of the expert a student could learn (learnability.json): the "
        "systematic share of its deviation from the mean action across seeds, the denoised "
        "expert, the distillation ceiling; give --episodes 0 --starts 0 to measure only these")
    lb.add_argument("--learnability", type=int, default=0, metavar="STATES",
                    help="states of the policy's rollouts at which the expert is searched with "
                    "--expert-seeds seeds (0: not measured)")
    lb.add_argument("--expert-seeds", type=int, default=4, help="seeds per state (>= 2)")
    lb.add_argument("--perturb", type=float, default=0.0, metavar="SCALE",
                    help="each seed searches its own copy of the state, N(0, SCALE^2) added to "
                    "qpos and qvel: is what it finds systematic in the state's neighbourhood?")
    lb.add_argument("--denoised-episodes", type=int, default=0,
                    help="whole episodes of the mean action plus the seed-averaged target "
                    "deviation (--expert-seeds searches per step)")
    lb.add_argument("--distill-episodes", type=int, default=0,
                    help="whole expert episodes a student is trained on (the last held out; "
                    "0: no distillation)")
    lb.add_argument("--dagger-rounds", type=int, default=0,
                    help="DAgger rounds after it: the student's episodes labelled by the expert")
    lb.add_argument("--dagger-episodes", type=int, default=3, help="student episodes per round")
    lb.add_argument("--student-episodes", type=int, default=10,
                    help="whole episodes each student is evaluated on")
    lb.add_argument("--epochs", type=int, default=100, help="the student's training epochs")
    be.add_argument("--table", nargs="+", metavar="DIR",
                    help="measure nothing: print one table of the settings measured in these "
                         "--out directories")
    be.set_defaults(func=cmd_bench_expert)

    bst = bench_sub.add_parser("step", help="the search's update against noise of the same size, "
                                           "step by step",
        description="From one policy: iterations of POLISH's data (the search from every t-th start of algo.rollouts rollouts), and the policy trained once from the same weights on the search's targets with their shift scaled by each --scales value, on the same offsets negated (the sign-flip control), and on Gaussian noise of the same size (--noise-draws draws); each trained policy's mean action over the same --episodes episodes (reset seeds 5000000+), paired against the untrained one. Along a real improvement direction the return rises with the step before it falls; along noise it only falls. About the search time of --draws iterations plus 1-10 s per trained policy.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    bst.add_argument("--config", help="the run's config (default: configs/<env>.yaml)")
    bst.add_argument("--env", help="gymnasium MuJoCo env id (sets env.id)")
    bst.add_argument("--init", help="the policy (.zip; default: the config's policy.init)")
    bst.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                     help="config override (repeatable), e.g. algo.rollouts=2")
    bst.add_argument("--scales", type=float, nargs="+", default=[0.5, 1.0, 2.0, 4.0],
                     help="multiples of the search's shift (1: what a run trains on; 0: the policy "
                          "itself, which must change nothing)")
    bst.add_argument("--epochs", type=int, nargs="+",
                     help="training epochs, one study per value (default: train.epochs)")
    bst.add_argument("--draws", type=int, default=3, help="iterations of search data")
    bst.add_argument("--noise-draws", type=int, default=2, help="noise targets per scale")
    bst.add_argument("--episodes", type=int, default=30, help="evaluation episodes per policy")
    bst.add_argument("--out", required=True, help="directory for step.json, step.md, step.csv")
    bst.set_defaults(func=cmd_bench_step)

    sp = bench_sub.add_parser("speedup", help="parallel segment search vs one global search",
        description='Figure 3c: parallel segment search against one global search. Real mode on 2 cores: about 10 min for Hopper-v5 with the defaults; emulated 32-worker cluster: about 15 min; model: seconds.',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sp.add_argument("--env", default="Hopper-v5", help="gymnasium MuJoCo env id")
    sp.add_argument("--policy", help="an SB3 PPO .zip (default: a fresh network)")
    sp.add_argument("--t", type=int, nargs="+", default=[1, 4, 32, 256, 1000])
    sp.add_argument("--workers", type=int, nargs="+", default=[1, 2],
                    help="worker counts measured on real compute")
    sp.add_argument("--episode-steps", type=int, default=1000, help="T")
    sp.add_argument("--env-kwargs", help="YAML mapping passed to gymnasium.make (default: "
                    "'{terminate_when_unhealthy: false}' where the env takes it, so trajectories "
                    "run their full length; '{}' for the env as it is)")
    sp.add_argument("--trajectories", type=int, default=1, help="trajectories per iteration")
    sp.add_argument("--stream-interval-ms", type=float,
                    default=SchedulingConfig.stream_interval_s * 1e3,
                    help="scheduling.stream_interval_s in ms: how often a rollout streams its start "
                         "states (0: each its own stream item)")
    sp.add_argument("--physics-step-us", type=float, default=None,
                    help="emulated mode: the physics step (us) to scale instead of measuring it "
                         "here, so that runs compared side by side sleep the same")
    sp.add_argument("--validation-episodes", type=int, default=0,
                    help="validation episodes after each update (0: the paper's iteration, "
                         "rollout + search + training; their time is reported apart)")
    # the search measured: --config's search section, then these (the default expert:
    # --num-actions 8 --simulations 0 --rollout-steps 64 --guard return_to_go); the Q bounds
    # start tree-wide (the authors'), so the global search and the segments do the same work
    from polish_dist.studies.speedup import SEARCH_DEFAULTS

    add_section_flags(sp, "search", SEARCH_DEFAULTS)
    sp.add_argument("--seed", type=int, default=0, help="seed of the rollouts and searches")
    sp.add_argument("--pipeline", choices=["on", "off", "both"], default="both",
                    help="start each segment as its start state is reached (on), after the "
                    "rollouts (off), or measure both")
    sp.add_argument("--mode", nargs="+", choices=["real", "emulated", "model"],
                    help="real compute here; an emulated 32-worker cluster (physics replaced by "
                    "a calibrated wait); the model fitted on one-worker runs",
                    default=["real", "model"])
    sp.add_argument("--emulated-workers", type=int, nargs="+", default=[2, 8, 32],
                    help="worker counts of the emulated cluster")
    sp.add_argument("--emulated-nodes", type=int, default=4,
                    help="ray.cluster_utils.Cluster nodes the emulated workers spread over")
    sp.add_argument("--emulate-scale", type=float, default=10.0,
                    help="emulated physics sleeps this many times the measured step time")
    sp.add_argument("--segment-batch", nargs="+", default=[None], type=_segment_batch,
                    help="scheduling.segment_batch values measured side by side for each t and W in "
                         "real and emulated mode (auto: sized from the segment time; 1: one "
                         "call per segment)")
    sp.add_argument("--model-workers", type=int, nargs="+", default=[8, 32, 128],
                    help="worker counts the model predicts")
    sp.add_argument("--address", help="real mode on a running Ray cluster ('auto' on a ray up "
                    "cluster); default: a local instance, or RAY_ADDRESS")
    sp.add_argument("--out", default="runs/bench_speedup",
                    help="directory for the table, CSV, JSON and PNG")
    sp.add_argument("--json", help="write the rows as JSON here")
    sp.set_defaults(func=cmd_bench_speedup)

    bf = bench_sub.add_parser("faults", description="Each fault injected into a small run "
                              "beside the undisturbed run: about 6 min on 2 cores.",
                              help="inject each fault into a small run; recovery "
                              "figures beside the undisturbed run")
    bf.add_argument("--out", help="write the markdown table here")
    bf.add_argument("--phases", nargs="*", choices=PHASES, metavar="PHASE",
                    help="instead: a process of each role killed at the start of each of these "
                    f"phases ({', '.join(PHASES)}; none named: all), one kill a run, each "
                    "beside the undisturbed run (about 20 s a run); exits 1 if any differs")
    bf.add_argument("--roles", nargs="*", choices=ROLES, metavar="ROLE",
                    help="with --phases: only these roles (default: all)")
    bf.add_argument("--random", type=int, default=0, metavar="N",
                    help="instead: N runs, each with --kills kills at moments drawn from "
                    "--seed (+ the run's index); exits 1 if any differs")
    bf.add_argument("--kills", type=int, default=3, help="with --random: kills a run")
    bf.add_argument("--seed", type=int, default=0, help="with --random: the first seed")
    bf.add_argument("--config", help="with --phases or --random: the run to disturb (default: "
                    "Hopper-v5, T = 40, t = 8, 2 iterations)")
    bf.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="with --config: an override")
    bf.set_defaults(func=cmd_bench_faults)

    so = bench_sub.add_parser(
        "soak", help="a long emulated 32-worker run with faults of every kind together",
        description="An emulated cluster (ray.cluster_utils) runs POLISH undisturbed, then again "
        "with MCTS workers killed, a segment hung and a node removed on a schedule drawn from "
        "--seed; the faulty run must end with the same weights and the same segments. Takes "
        "about 2 x --minutes plus a minute; exits 1 if the faulty run differs.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    so.add_argument("--workers", type=int, default=32, help="MCTS workers")
    so.add_argument("--nodes", type=int, default=4, help="emulated worker nodes")
    so.add_argument("--minutes", type=float, default=10.0,
                    help="length of the undisturbed run (the number of iterations follows)")
    so.add_argument("--iterations", type=int, help="instead of --minutes")
    so.add_argument("--seed", type=int, default=0, help="seed of the fault schedule")
    so.add_argument("--kills", type=int, default=3, help="MCTS workers killed")
    so.add_argument("--hangs", type=int, default=1, help="segments hung (worker SIGSTOPped)")
    so.add_argument("--node-removals", type=int, default=1, help="nodes removed")
    so.add_argument("--episode-steps", type=int, default=200, help="T")
    so.add_argument("--rollouts", type=int, default=4, help="trajectories per iteration")
    so.add_argument("--segment-timeout", type=float, default=20.0,
                    help="fault_tolerance.segment_timeout_s: how soon the hung segment is found")
    so.add_argument("--out", help="write the markdown table (and a .json) here")
    so.set_defaults(func=cmd_bench_soak)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from polish_dist.runtime import one_torch_thread

    one_torch_thread()
    try:
        return int(args.func(args) or 0)
    except PolishError as exc:
        print(f"polish-dist: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("polish-dist: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
