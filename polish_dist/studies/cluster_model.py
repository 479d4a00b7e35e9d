"""POLISH's and PPO's wall-clock on a W-worker cluster, modelled from the times a run measured
here. A model, not a measurement: it takes each part's measured compute and assumes the
parallel parts divide over W workers with no loss beyond the schedule's own.

POLISH, per iteration (metrics.jsonl of a run):
    the segments' search on W workers: greedy list scheduling of the measured segment times,
        each released when its start state was reached (``telemetry.release_schedule``;
        the rollouts as measured, one rollout worker)
  + training and the broadcast of the weights, as measured (one learner)
  + validation: its measured time divided over W rollout workers (ceil(episodes / W) rounds
        of the mean episode).
PPO, per update (its metrics.jsonl, ``time/ppo_rollout_s`` and ``time/ppo_update_s``):
    collecting its 2048 steps over W envs (the measured rollout time / W)
  + its gradient update, as measured (one learner).
Evaluations are left out of both, as they are from every wall-clock in docs/results.md.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from polish_dist.distributed.telemetry import release_schedule
from polish_dist.metrics import read_metrics


def polish_seconds(logdir: Path, workers: int) -> list[tuple[int, float]]:
    """(iteration, modelled wall-clock so far) for a POLISH run on ``workers`` workers."""
    from polish_dist.config import load_config

    algo = load_config(logdir / "config.yaml").algo
    episodes = algo.validation_episodes * (2 if algo.validation == "paired" else 1)
    out, total = [(0, 0.0)], 0.0
    for r in read_metrics(logdir):
        if r["iteration"] == 0 or "segments/seconds" not in r:
            continue
        search = release_schedule(r["segments/release"], r["segments/seconds"], workers)
        validation = r.get("time/validation_s", 0.0) or 0.0
        if episodes:
            validation *= math.ceil(episodes / workers) / episodes
        total += search + r["time/train_s"] + r["time/broadcast_s"] + validation
        out.append((r["iteration"], total))
    return out


def ppo_seconds(logdir: Path, workers: int) -> list[tuple[int, float, float]]:
    """(env steps, modelled wall-clock, evaluation return) at each evaluated PPO update."""
    out = []
    for r in read_metrics(logdir):
        if r["iteration"] == 0:
            out.append((0, 0.0, r["eval/return_mean"]))
            continue
        if r.get("time/ppo_rollout_s") is None:
            continue
        out.append((int(r["env_steps/real_total"]),
                    r["time/ppo_rollout_s"] / workers + r["time/ppo_update_s"],
                    r["eval/return_mean"]))
    return out


def compare(polish_dir: Path, ppo_dir: Path, workers: int = 32) -> dict:
    """POLISH's modelled end time and final return, and PPO's return at the last evaluation
    its own model puts at or before that time (None where PPO's run ended sooner in its
    modelled time: then its whole curve is within POLISH's time)."""
    polish = polish_seconds(polish_dir, workers)
    metrics = read_metrics(polish_dir)
    end = polish[-1][1]
    ppo = ppo_seconds(ppo_dir, workers)
    within = [p for p in ppo if p[1] <= end + 1e-9]
    return {"workers": workers, "polish_s": end, "polish_return": metrics[-1]["eval/return_mean"],
            "ppo_s_at_its_end": ppo[-1][1] if ppo else float("nan"),
            "ppo_steps_within": within[-1][0] if within else 0,
            "ppo_return_within": within[-1][2] if within else float("nan"),
            "ppo_covers_polish_time": bool(ppo) and ppo[-1][1] >= end}


def model_table(out: Path, env_id: str, seeds, workers: int = 32) -> str:
    """One line per seed with both a POLISH run and a PPO (same real env steps) run."""
    lines = [f"| env | seed | POLISH on {workers} workers (s, modelled) | POLISH final return | "
             f"PPO on {workers} envs at that time (s, modelled) | PPO steps by then | PPO "
             "return by then |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    rows = []
    for seed in seeds:
        p = out / env_id / "polish" / f"seed_{seed}"
        q = out / env_id / "ppo_steps" / f"seed_{seed}"
        if not (p / "metrics.jsonl").is_file() or not (q / "metrics.jsonl").is_file():
            continue
        c = compare(p, q, workers)
        rows.append(c)
        note = "" if c["ppo_covers_polish_time"] else " (its whole run)"
        lines.append(f"| {env_id} | {seed} | {c['polish_s']:.0f} | {c['polish_return']:.0f} | "
                     f"{min(c['polish_s'], c['ppo_s_at_its_end']):.0f}{note} | "
                     f"{c['ppo_steps_within']:,} | {c['ppo_return_within']:.0f} |")
    if rows:
        lines.append(f"| {env_id} | mean | {np.mean([r['polish_s'] for r in rows]):.0f} | "
                     f"{np.mean([r['polish_return'] for r in rows]):.0f} | | | "
                     f"{np.mean([r['ppo_return_within'] for r in rows]):.0f} |")
    return "\n".join(lines) + "\n"
