"""POLISH's and PPO's wall-clock on a W-worker cluster, modelled from the times a run measured
here. A model, not a measurement: it takes each part's measured compute and assumes the
parallel parts divide over W workers with no loss beyond the schedule's own.

POLISH, per iteration (metrics.jsonl of a run):
    the segments' search on W workers: greedy list scheduling of the measured segment times,
        each released when its start state was reached (``telemetry.release_schedule``;
        the rollouts as measured, one rollout worker)
  + training and the broadcast of the weights, as measured (one learner)
  + validation over W rollout workers: ceil(episodes / W) rounds, each as long as its longest
        episode, taken to be a whole T-step one (the episodes' lengths aren't logged; T is
        their bound, so this leans against POLISH) at the measured time per validation step;
        on one worker, the measured time
  + the Ray overhead the iteration measured (``time/ray_overhead_s``: the driver's and the
        calls' share beyond the search itself).
PPO, per update (its metrics.jsonl, ``time/ppo_rollout_s`` and ``time/ppo_update_s``):
    collecting its 2048 steps over W envs (the measured rollout time / W)
  + its gradient update, as measured (one learner).
Evaluations are left out of both, as they are from every wall-clock in docs/results.md. The two
are compared at the same modelled time: the earlier of the two runs' ends, each method's
return the last evaluation at or before it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from polish_dist import metric_keys as mk
from polish_dist.distributed.telemetry import release_schedule
from polish_dist.metrics import read_metrics


def polish_seconds(logdir: Path, workers: int) -> list[tuple[int, float]]:
    """(iteration, modelled wall-clock so far) for a POLISH run on ``workers`` workers."""
    from polish_dist.config import load_config

    config = load_config(logdir / "config.yaml")
    v, T = config.validation, config.env.max_episode_steps
    episodes = v.episodes * (2 if v.mode == "paired" else 1)
    out, total = [(0, 0.0)], 0.0
    for r in read_metrics(logdir):
        if r["iteration"] == 0 or mk.SEGMENTS_SECONDS not in r:
            continue
        search = release_schedule(r[mk.SEGMENTS_RELEASE], r[mk.SEGMENTS_SECONDS], workers)
        validation = r.get(mk.TIME_VALIDATION_S, 0.0) or 0.0
        steps = r.get(mk.ENV_STEPS_VALIDATION) or 0
        if episodes and steps and workers > 1:  # rounds of whole T-step episodes
            validation = math.ceil(episodes / workers) * T * validation / steps
        elif episodes:  # (runs that didn't count their validation steps: the mean episode)
            validation *= math.ceil(episodes / workers) / episodes
        total += (search + r[mk.TIME_TRAIN_S] + r[mk.TIME_BROADCAST_S] + validation
                  + (r.get(mk.TIME_RAY_OVERHEAD_S) or 0.0))
        out.append((r["iteration"], total))
    return out


def ppo_seconds(logdir: Path, workers: int) -> list[tuple[int, float, float]]:
    """(env steps, modelled wall-clock, evaluation return) at each evaluated PPO update."""
    out = []
    for r in read_metrics(logdir):
        if r["iteration"] == 0:
            out.append((0, 0.0, r[mk.EVAL_RETURN_MEAN]))
            continue
        if r.get(mk.TIME_PPO_ROLLOUT_S) is None:
            continue
        out.append((int(r[mk.ENV_STEPS_REAL_TOTAL]),
                    r[mk.TIME_PPO_ROLLOUT_S] / workers + r[mk.TIME_PPO_UPDATE_S],
                    r[mk.EVAL_RETURN_MEAN]))
    return out


def compare(polish_dir: Path, ppo_dir: Path, workers: int = 32) -> dict:
    """Both methods at the same modelled time, the earlier of the two runs' modelled ends:
    each one's return at its last evaluation at or before it."""
    polish = polish_seconds(polish_dir, workers)
    evals = {r["iteration"]: r.get(mk.EVAL_RETURN_MEAN) for r in read_metrics(polish_dir)}
    ppo = ppo_seconds(ppo_dir, workers)
    end = polish[-1][1]
    ppo_end = ppo[-1][1] if ppo else float("nan")
    common = min(end, ppo_end) if ppo else end
    ours = [evals.get(it) for it, s in polish if s <= common + 1e-9
            if evals.get(it) is not None and np.isfinite(evals.get(it))]
    theirs = [p for p in ppo if p[1] <= common + 1e-9]
    return {"workers": workers, "polish_s": end, "ppo_s": ppo_end, "common_s": common,
            "polish_return": ours[-1] if ours else float("nan"),
            "polish_final_return": evals[polish[-1][0]],
            "ppo_steps_within": theirs[-1][0] if theirs else 0,
            "ppo_return_within": theirs[-1][2] if theirs else float("nan")}


def model_table(out: Path, env_id: str, seeds, workers: int = 32) -> str:
    """One line per seed with both a POLISH run and a PPO (same real env steps) run."""
    lines = [f"| env | seed | POLISH's run on {workers} workers (s, modelled) | PPO's on "
             f"{workers} envs (s, modelled) | compared at (s) | POLISH's return then | PPO's "
             "steps by then | PPO's return then |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    rows = []
    for seed in seeds:
        p = out / env_id / "polish" / f"seed_{seed}"
        q = out / env_id / "ppo_steps" / f"seed_{seed}"
        if not (p / "metrics.jsonl").is_file() or not (q / "metrics.jsonl").is_file():
            continue
        c = compare(p, q, workers)
        rows.append(c)
        lines.append(f"| {env_id} | {seed} | {c['polish_s']:.0f} | {c['ppo_s']:.0f} | "
                     f"{c['common_s']:.0f} | {c['polish_return']:.0f} | "
                     f"{c['ppo_steps_within']:,} | {c['ppo_return_within']:.0f} |")
    if rows:
        lines.append(f"| {env_id} | mean | {np.mean([r['polish_s'] for r in rows]):.0f} | "
                     f"{np.mean([r['ppo_s'] for r in rows]):.0f} | "
                     f"{np.mean([r['common_s'] for r in rows]):.0f} | "
                     f"{np.mean([r['polish_return'] for r in rows]):.0f} | | "
                     f"{np.mean([r['ppo_return_within'] for r in rows]):.0f} |")
    return "\n".join(lines) + "\n"
