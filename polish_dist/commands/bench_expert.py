"""``polish-dist bench search``, ``bench expert``, ``bench step`` and ``bench refit``: the
search's throughput, the expert against the policy's mean action, the learning step against its
controls, and how much of the residual learner's step is its own fit's draw."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from polish_dist.commands.flags import (add_section_flags, add_set_flag, default_config,
                                        section_overrides)
from polish_dist.errors import PolishError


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
    config = load_config(args.config or default_config(args.env), overrides)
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
                                         "student_episodes": 1, "epochs": 1, "residuals": 0,
                                         "rescue": 0, "rescue_episodes": 1,
                                         "spread_candidates": 2, "scale_episodes": 0})
    bad = [a for a in args.residual_scales if not a > 0]
    if bad:
        raise PolishError(f"bench expert: --residual-scales {bad[0]:g}: must be > 0")
    if not args.weight_clip > 0:
        raise PolishError(f"bench expert: --weight-clip = {args.weight_clip:g}: must be > 0")
    if args.weigh_by != "none" and not (args.distill_episodes or args.distill_from != "expert"):
        raise PolishError(f"bench expert: --weigh-by {args.weigh_by} weighs a student's labels: "
                          "give --distill-episodes or --distill-from")
    if args.rescue_actor and not Path(args.rescue_actor).is_file():
        raise PolishError(f"bench expert: --rescue-actor {args.rescue_actor}: no such file")
    if args.student_width is not None and args.student_width < 1:
        raise PolishError(f"bench expert: --student-width = {args.student_width}: must be >= 1")
    bad = [lr for lr in args.distill_lr if not lr > 0]
    if bad:
        raise PolishError(f"bench expert: --distill-lr {bad[0]:g}: must be > 0")
    if (args.learnability or args.denoised_episodes or args.distill_episodes
            or args.distill_from != "expert" or args.rescue):
        from polish_dist.studies.bench_learnability import bench_learnability

        result = bench_learnability(
            config, init, Path(args.out), states=args.learnability, seeds=args.expert_seeds,
            rollouts=args.rollouts, denoised_episodes=args.denoised_episodes,
            distill_episodes=args.distill_episodes, dagger_rounds=args.dagger_rounds,
            dagger_episodes=args.dagger_episodes, eval_episodes=args.student_episodes,
            epochs=args.epochs, learning_rates=tuple(args.distill_lr), perturb=args.perturb,
            distill_from=args.distill_from, student_width=args.student_width,
            residuals=args.residuals, rescue_notice=args.rescue,
            rescue_episodes=args.rescue_episodes, rescue_actor=args.rescue_actor,
            weigh_by=args.weigh_by, spread_candidates=args.spread_candidates,
            weight_clip=args.weight_clip, residual_scales=tuple(args.residual_scales),
            scale_episodes=args.scale_episodes, jobs=args.jobs)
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
    if args.learner == "residual":
        _check_counts("bench step", args, {"residuals": 1})
        if not args.distill_lr > 0:
            raise PolishError(f"bench step: --distill-lr {args.distill_lr:g}: must be > 0")
        if not args.weight_clip > 0:
            raise PolishError(f"bench step: --weight-clip {args.weight_clip:g}: must be > 0")
    elif args.weigh_by != "none":
        raise PolishError(f"bench step: --weigh-by {args.weigh_by} weighs the residual "
                          "learner's rows: it needs --learner residual")
    result = step_study(config, init, Path(args.out), scales=args.scales, epochs=args.epochs,
                        draws=args.draws, noise_draws=args.noise_draws, episodes=args.episodes,
                        learner=args.learner, members=args.residuals,
                        learning_rate=args.distill_lr, weigh_by=args.weigh_by,
                        weight_clip=args.weight_clip, pool=args.pool)
    print(result["table"], end="")
    print(f"wrote {args.out}/step.json, step.md and step.csv ({result['seconds']:.0f}s)")
    return 0


def _add_search(bench_sub) -> None:
    """``bench search``."""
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


def _add_expert(bench_sub) -> None:
    """``bench expert``."""
    be = bench_sub.add_parser("expert", help="the search expert against the policy's mean action",
        description="The search expert against the policy's mean action from the same states: whole episodes from reset seeds 3000000+ (return, falls, time and simulator steps per step), and segments from the policy's rollouts (seeds 4000000+) by return-to-go (the segment, then the mean action to T) and by segment reward, with 95%% confidence intervals. About 50 s per Hopper-v5 episode per job with the default expert (75 s on Walker2d-v5, 2 min on Ant-v5), plus 1-4 s per segment start.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    be.add_argument("--config", help="the run's config (default: configs/<env>.yaml)")
    be.add_argument("--env", help="gymnasium MuJoCo env id (sets env.id)")
    be.add_argument("--init", help="the policy (.zip; default: the config's policy.init)")
    add_set_flag(be, "search.rollout_steps=0")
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
                    "qpos and qvel: is what it finds systematic in the state's neighbourhood? "
                    "The denoised episodes and the distillation's labels too, carried back to "
                    "the exact state")
    lb.add_argument("--denoised-episodes", type=int, default=0,
                    help="whole episodes of the mean action plus the seed-averaged target "
                    "deviation (--expert-seeds searches per step)")
    lb.add_argument("--distill-episodes", type=int, default=0,
                    help="whole expert episodes a student is trained on (the last held out; "
                    "0: no distillation)")
    lb.add_argument("--distill-from", choices=("expert", "denoised", "kept"), default="expert",
                    help="the student's data: --distill-episodes episodes of the expert acting, "
                    "or the denoised episodes kept in this --out (each state labelled with the "
                    "target averaged over --expert-seeds seeds; the last held out; the student "
                    "evaluated from the resets after theirs); kept: those and every DAgger "
                    "round's labelled episodes kept there, whatever student visited them (no "
                    "new rounds)")
    lb.add_argument("--student-width", type=int, metavar="UNITS",
                    help="the student's actor widened to UNITS per hidden layer, computing the "
                    "policy's mean until trained (default: the policy's own network); with "
                    "--residuals, each residual's width")
    lb.add_argument("--residuals", type=int, default=0, metavar="N",
                    help="a residual student: N networks of the actor's shape beside the frozen "
                    "policy, each regressed onto the targets' offsets from its mean, their "
                    "average added to it (saved as one SB3 actor; 0: the policy's own weights "
                    "regressed)")
    lb.add_argument("--weigh-by", choices=("none", "spread"), default="none",
                    help="spread: each label's squared error weighted by how much the choice of "
                    "action matters at its state (the std of the candidates' Q in one search "
                    "from the state rebuilt from its observation, over the training states' "
                    "mean; kept beside each label file), so the student's errors count by what "
                    "they cost rather than by how often their states come")
    lb.add_argument("--spread-candidates", type=int, default=32, metavar="K",
                    help="the candidates of the search each spread is measured with")
    lb.add_argument("--weight-clip", type=float, default=5.0,
                    help="the largest weight a state gets (the training states' mean is 1)")
    lb.add_argument("--residual-scales", type=float, nargs="+", default=[], metavar="A",
                    help="the residual student's correction multiplied by each A (a student "
                    "regressed onto noisy offsets is shrunk toward zero; its direction may be "
                    "worth a longer step), each over --scale-episodes episodes from resets of "
                    "their own (6600000+); the best is the round's student, evaluated beside "
                    "its unscaled self")
    lb.add_argument("--scale-episodes", type=int, default=0, metavar="N",
                    help="whole episodes each scale is tried on (default: --student-episodes)")
    lb.add_argument("--dagger-rounds", type=int, default=0,
                    help="DAgger rounds after it: the student's episodes labelled by the expert")
    lb.add_argument("--dagger-episodes", type=int, default=3, help="student episodes per round")
    lb.add_argument("--student-episodes", type=int, default=10,
                    help="whole episodes each student is evaluated on")
    lb.add_argument("--epochs", type=int, default=100, help="the student's training epochs")
    lb.add_argument("--distill-lr", type=float, nargs="+", default=[1e-3, 1e-4, 1e-5],
                    help="the student's learning rates (Adam): one fit each, the best on the "
                    "held-out episode kept")
    lb.add_argument("--rescue", type=int, default=0, metavar="NOTICE",
                    help="from NOTICE steps before each early end (the env's termination before "
                    "T) of the actor's episodes (reset seeds 6200000+), the expert (averaged "
                    "over --expert-seeds seeds) takes over for NOTICE + 20 steps, then the actor "
                    "for 100: is the episode kept up, against the actor alone from a nearby copy "
                    "of the state (--perturb, or 1e-3)? (0: not measured)")
    lb.add_argument("--rescue-episodes", type=int, default=200,
                    help="the actor's episodes the early ends are found in")
    lb.add_argument("--rescue-actor", metavar="ZIP",
                    help="the actor (an SB3 .zip, e.g. a distillation's student_<r>.zip; "
                    "default: the policy)")
    be.add_argument("--table", nargs="+", metavar="DIR",
                    help="measure nothing: print one table of the settings measured in these "
                         "--out directories")
    be.set_defaults(func=cmd_bench_expert)


def _add_step(bench_sub) -> None:
    """``bench step``."""
    bst = bench_sub.add_parser("step", help="the search's update against noise of the same size, "
                                           "step by step",
        description="From one policy: iterations of POLISH's data (the search from every t-th start of algo.rollouts rollouts), and the policy trained once from the same weights on the search's targets with their shift scaled by each --scales value, on the same offsets negated (the sign-flip control), and on Gaussian noise of the same size (--noise-draws draws); each trained policy's mean action over the same --episodes episodes (reset seeds 5000000+), paired against the untrained one. Along a real improvement direction the return rises with the step before it falls; along noise it only falls. About the search time of --draws iterations plus 1-10 s per trained policy.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    bst.add_argument("--config", help="the run's config (default: configs/<env>.yaml)")
    bst.add_argument("--env", help="gymnasium MuJoCo env id (sets env.id)")
    bst.add_argument("--init", help="the policy (.zip; default: the config's policy.init)")
    add_set_flag(bst, "algo.rollouts=2")
    bst.add_argument("--scales", type=float, nargs="+", default=[0.5, 1.0, 2.0, 4.0],
                     help="multiples of the search's shift (1: what a run trains on; 0: the policy "
                          "itself, which must change nothing)")
    bst.add_argument("--epochs", type=int, nargs="+",
                     help="training epochs, one study per value (default: train.epochs)")
    bst.add_argument("--draws", type=int, default=3, help="iterations of search data")
    bst.add_argument("--noise-draws", type=int, default=2, help="noise targets per scale")
    bst.add_argument("--episodes", type=int, default=30, help="evaluation episodes per policy")
    bst.add_argument("--learner", choices=["policy", "residual"], default="policy",
                     help="policy: the run's update of the policy's weights (train.*); residual: "
                          "the policy frozen and a correction fitted beside it (the bench expert "
                          "student), its best epoch on every 5th segment held out")
    bst.add_argument("--residuals", type=int, default=5,
                     help="the residual learner's members (their average is the correction)")
    bst.add_argument("--distill-lr", type=float, default=1e-3,
                     help="the residual learner's Adam learning rate")
    bst.add_argument("--weigh-by", choices=["none", "spread"], default="none",
                     help="the residual learner's row weights: spread, the std of the root "
                          "candidates' Q over the training rows' mean (how much the action "
                          "matters there)")
    bst.add_argument("--weight-clip", type=float, default=5.0, help="the weights' cap")
    bst.add_argument("--pool", action="store_true",
                     help="train once on every draw's rows together (what a run aggregating "
                          "--draws iterations of this policy holds) rather than on each apart")
    bst.add_argument("--out", required=True, help="directory for step.json, step.md, step.csv; "
                                                  "each draw's rows are kept in its draws/")
    bst.set_defaults(func=cmd_bench_step)


def cmd_bench_refit(args) -> int:
    from polish_dist.studies.refit import format_report, refit_study

    report = refit_study(args.checkpoint, args.seeds, args.epochs, args.out,
                         warm_start=args.warm_start, members=args.members)
    print("\n".join(format_report(report)))
    if args.out:
        print(f"wrote {args.out}/refit.json ({report['seconds']:.0f}s)")
    return 0


def _add_refit(bench_sub) -> None:
    """``bench refit``."""
    br = bench_sub.add_parser("refit", help="the residual learner's fit redrawn: how much of its "
                                            "step is its own seed",
        description="From a residual-learner run's checkpoint (train.learner: residual): its rows refitted as the learner would at the next iteration, once per --seeds value. Prints each fit's move from the policy in use (mean |mean difference| / std, on all rows and on the newest iteration's), how far apart the fits are, and each fit's held-out error against train.residual_epochs when --epochs is larger. About 2 s per 1,000 rows per 100 epochs on one core.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    br.add_argument("checkpoint", help="a run directory (its newest intact checkpoint) or a "
                                       "checkpoint directory")
    br.add_argument("--seeds", type=int, nargs="+", default=[1, 2], help="one fit per seed")
    br.add_argument("--epochs", type=int,
                    help="epochs per fit (default: the run's train.residual_epochs)")
    br.add_argument("--members", type=int,
                    help="members per fit (default: the run's train.residual_members)")
    br.add_argument("--warm-start", action="store_true",
                    help="fit from the policy in use's correction; by default from zero, "
                         "as the learner fits")
    br.add_argument("--out", help="directory for refit.json")
    br.set_defaults(func=cmd_bench_refit)


def register(bench_sub) -> None:
    """Add ``search``, ``expert``, ``step`` and ``refit`` to the bench subcommands."""
    _add_search(bench_sub)
    _add_expert(bench_sub)
    _add_step(bench_sub)
    _add_refit(bench_sub)
