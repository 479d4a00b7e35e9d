"""``polish-dist bench speedup``, ``bench faults`` and ``bench soak``: the distributed system's
speed and its recovery from faults."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from polish_dist.commands.flags import add_section_flags, add_set_flag, section_overrides
from polish_dist.errors import PolishError


def cmd_bench_speedup(args) -> int:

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

    config = load_config(args.config, args.set or []) if args.config else None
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


def _add_speedup(bench_sub) -> None:
    """``bench speedup``."""
    from polish_dist.config import SchedulingConfig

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


def _add_faults(bench_sub) -> None:
    """``bench faults``."""
    from polish_dist.distributed.callbacks import PHASES, ROLES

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
    add_set_flag(bf)
    bf.set_defaults(func=cmd_bench_faults)


def _add_soak(bench_sub) -> None:
    """``bench soak``."""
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


def register(bench_sub) -> None:
    """Add ``speedup``, ``faults`` and ``soak`` to the bench subcommands."""
    _add_speedup(bench_sub)
    _add_faults(bench_sub)
    _add_soak(bench_sub)
