"""``polish-dist pretrain`` and ``ppo``: SB3 PPO from scratch (the initial policies) and
continued (the baseline)."""

from __future__ import annotations

import argparse

from polish_dist.errors import PolishError


def cmd_pretrain(args) -> int:
    from polish_dist.studies.ppo import pretrain

    pretrain(args.env, args.out, iterations=args.iterations, n_steps=args.n_steps,
             seed=args.seed, normalize=not args.no_normalize,
             max_episode_steps=args.max_episode_steps, hyperparams=args.hyperparams,
             save_every_s=args.save_every_s)
    return 0


def cmd_ppo(args) -> int:
    from polish_dist.studies.ppo import GateSpec, continue_ppo, parse_ppo_kwargs

    gate = None  # (GateSpec refuses bad values, a negative --gate-episodes among them)
    if (args.gate_confirm or args.gate_seed is not None) and not args.gate_episodes:
        flag = "--gate-confirm" if args.gate_confirm else "--gate-seed"
        raise PolishError(f"ppo: {flag} without a gate: give --gate-episodes too")
    if args.gate_episodes:
        gate = GateSpec(args.gate_episodes, seed=args.gate_seed, z=args.gate_z,
                        every=args.gate_every, confirm=args.gate_confirm)
    continue_ppo(args.init, args.env, args.logdir, seconds=args.seconds,
                 timesteps=args.timesteps, n_envs=args.envs, eval_every=args.eval_every,
                 eval_episodes=args.eval_episodes, seed=args.seed,
                 ppo_kwargs=parse_ppo_kwargs(args.ppo_set), gate=gate)
    return 0


def register(sub) -> None:
    """Add ``pretrain`` and ``ppo`` to the subcommands."""
    pre = sub.add_parser("pretrain", help="pretrain the initial policy with SB3 PPO",
        description='SB3 PPO from scratch, as the paper makes its initial policies. On 2 cores: about 25 min for 1000 iterations (2M steps) on Hopper-v5 or Walker2d-v5, twice that on Ant-v5.',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    pre.add_argument("--env", required=True, help="gymnasium MuJoCo env id")
    pre.add_argument("--out", required=True, help="directory for ppo.zip, its VecNormalize "
                     "statistics and TensorBoard logs")
    pre.add_argument("--iterations", type=int, default=1000,
                     help="PPO iterations (the paper: 1000)")
    pre.add_argument("--n-steps", type=int,
                     help="env steps per PPO iteration (default: 2048, or the set's)")
    pre.add_argument("--hyperparams", default="sb3", choices=["sb3", "zoo-tuned"],
                     help="sb3: SB3's defaults (the paper's recipe); zoo-tuned: "
                     "rl-baselines3-zoo's tuned set for the env (Ant: n_steps 512, batch 32, "
                     "gamma 0.98, ...)")
    pre.add_argument("--seed", type=int, default=0, help="PPO's seed")
    pre.add_argument("--max-episode-steps", type=int,
                     help="episode horizon (default: the env's own limit)")
    pre.add_argument("--no-normalize", action="store_true", help="no VecNormalize")
    pre.add_argument("--save-every-s", type=float, default=300.0,
                     help="seconds between the saves in OUT/resume that the same command "
                     "resumes from")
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
    ppo.add_argument("--gate-confirm", type=int, default=0,
                     help="an update that passes must pass again with this many more fresh "
                     "episodes pooled in (POLISH's validation.confirm_episodes; 0: none)")
    ppo.add_argument("--gate-seed", type=int,
                     help="the gate's first reset seed (POLISH's validation.seed; default: "
                     "the PPO seed's own block)")
    ppo.set_defaults(func=cmd_ppo)
