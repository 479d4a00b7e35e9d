"""What an iteration reports: the metrics row (TensorBoard and ``metrics.jsonl``), the ideal
schedule Ray's overhead is measured against, and the lines the driver prints.

Ray's share of an iteration: what the rollout + search phase took beyond the best schedule of
the measured compute (each segment released when its start state existed, on the first free
worker: dispatch, transfers, waiting on results and stragglers), plus the hand-off of the data
to the learner and the broadcast of the new weights.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from polish_dist.algorithm.learning.train_stats import TrainStats
from polish_dist.metrics import iteration_metrics

if TYPE_CHECKING:  # (a type only: this module reads numbers and imports no Ray)
    from polish_dist.distributed.pipeline import Collected


def release_schedule(releases, durations, workers: int) -> float:
    """Makespan of greedy list scheduling with release times: tasks in release order (ties in
    the given, i.e. submission, order), each on the first free worker."""
    free = np.zeros(workers)
    end = 0.0
    order = sorted(range(len(durations)), key=lambda i: releases[i])
    for release, duration in ((releases[i], durations[i]) for i in order):
        w = int(free.argmin())
        free[w] = max(free[w], release) + duration
        end = max(end, free[w])
    return float(end)


def releases(collected: Collected, rollout_workers: int, pipeline: bool) -> list[float]:
    """When each segment could start at the earliest, from the iteration's start: once its
    start state exists (pipelined) or once the rollouts are done (not pipelined)."""
    offsets, ready_at = {}, {}
    for j in sorted(collected.trajectories):  # a rollout worker rolls its trajectories in turn
        w = j % rollout_workers
        offsets[j] = ready_at.get(w, 0.0)
        ready_at[w] = offsets[j] + collected.trajectories[j].seconds
    rollouts_done = max(ready_at.values(), default=0.0)
    out = []
    for o in collected.outcomes:
        _, j, index = o.key
        if pipeline:
            times = collected.trajectories[j].start_times if j in collected.trajectories else []
            times = times or [0.0]
            out.append(offsets.get(j, 0.0) + times[min(index, len(times) - 1)])
        else:
            out.append(rollouts_done)
    return out


@dataclass
class IterationTimes:
    """When each phase of an iteration ended (``time.perf_counter``), as the driver saw it."""

    began: float
    search_done: float = math.nan
    train_began: float = math.nan
    train_done: float = math.nan
    broadcast_done: float = math.nan
    validated: float = math.nan
    eval_done: float = math.nan


@dataclass(frozen=True)
class Layout:
    """What the ideal schedule is computed for: the run's workers and whether it pipelines."""

    workers: int
    rollout_workers: int
    pipeline: bool


def iteration_row(it: int, collected: Collected, train: TrainStats, ev: tuple[float, float],
                  verdict, previous: dict, tm: IterationTimes, layout: Layout,
                  wall_clock_s: float, run_clock_s: float) -> tuple[dict, dict]:
    """(the scalars of iteration ``it``: ``metrics.iteration_metrics``' and the Ray run's
    timing, scheduling and overhead; the per-segment lists for ``metrics.jsonl``)."""
    summaries = [o.summary for o in collected.outcomes]
    row = iteration_metrics(it, list(collected.trajectories.values()), summaries, train, ev,
                            verdict, previous)
    seg_seconds = np.array([s.seconds for s in summaries])
    rollout_s = (collected.rollouts_done_at or tm.search_done) - tm.began
    search_s = tm.search_done - collected.search_began
    train_s = tm.train_done - tm.train_began
    broadcast_s = tm.broadcast_done - tm.train_done
    iteration_s = tm.eval_done - tm.began
    release = releases(collected, layout.rollout_workers, layout.pipeline)
    ideal = release_schedule(release, seg_seconds.tolist(), layout.workers)
    # (the training call's wall-clock beyond the learner's compute: the round trip, the fetch
    # of data not yet prefetched, and any wait for the prefetches still queued)
    handoff_s = max(0.0, train_s - (train.compute_s if train.compute_s is not None
                                    else train_s))
    search_overhead = max(0.0, (tm.search_done - tm.began) - ideal)
    ray_overhead = search_overhead + handoff_s + broadcast_s
    sched = collected.stats
    row.update({
        "search/calls": sched.calls,
        # the driver's serial work: its busy share of the search phase, and of that the time
        # spent submitting calls and reading their summaries
        "search/driver_busy_share": collected.driver_busy_s / search_s if search_s > 0 else None,
        "search/driver_call_s": sched.driver_s,
        "search/retries": sched.retries,
        "search/timeouts": sched.timeouts,
        "search/worker_failures": sched.worker_failures,
        "time/rollout_s": rollout_s, "time/search_s": search_s, "time/train_s": train_s,
        "time/broadcast_s": broadcast_s, "time/handoff_s": handoff_s,
        "time/validation_s": tm.validated - tm.broadcast_done,
        "time/eval_s": tm.eval_done - tm.validated,
        "time/iteration_s": iteration_s,
        "time/ideal_rollout_search_s": ideal,
        "time/ray_overhead_s": ray_overhead,
        "time/search_overhead_s": search_overhead,  # its part in the rollout + search phase
        "time/ray_overhead_share": ray_overhead / iteration_s if iteration_s > 0 else None,
        "time/segment_mean_s": float(seg_seconds.mean()),
        "time/segment_max_s": float(seg_seconds.max()),
        "time/segment_p50_s": float(np.median(seg_seconds)),
        "time/segment_total_s": float(seg_seconds.sum()),
        # training wall-clock so far (evaluations excluded); run_clock: everything
        "time/wall_clock_s": wall_clock_s,
        "time/run_clock_s": run_clock_s,
    })
    extra = {"segments/seconds": [round(float(x), 6) for x in seg_seconds],
             "segments/release": [round(float(x), 6) for x in release],
             "segments/worker": [o.worker for o in collected.outcomes],
             # when each segment's search began and ended on its worker (Unix time): where a
             # worker waited between its segments
             "segments/received": [round(s.received, 6) for s in summaries],
             "segments/finished": [round(s.finished, 6) for s in summaries]}
    return row, extra


def best_iteration(history: list[dict]) -> int | None:
    """The iteration (>= 1: one with a checkpoint) with the highest evaluation return."""
    scored = [(r["eval/return_mean"], r["iteration"]) for r in history
              if r.get("iteration", 0) >= 1 and r.get("eval/return_mean") is not None
              and math.isfinite(r["eval/return_mean"])]
    return max(scored)[1] if scored else None


def progress_line(it: int, iterations: int, rollouts_done: int, rollouts: int, done: int,
                  known: int, elapsed: float) -> str:
    """The search phase, live: segments searched of those known so far (more appear while
    rollouts run), and an ETA from the rate so far once every segment is known."""
    if rollouts_done < rollouts:
        total, eta = f"{known}+ (rollouts {rollouts_done}/{rollouts} running)", ""
    else:
        total, eta = str(known), ""
        if 0 < done < known and elapsed > 0:
            eta = f"  ETA {(known - done) * elapsed / done:.0f}s"
    return f"iter {it}/{iterations}  searching: {done}/{total} segments  {elapsed:.0f}s{eta}"


def summary_line(row: dict, total: int, horizon: int) -> str:
    ev = row.get("eval/return_mean")
    ev_txt = f"eval {ev:.1f} ± {row['eval/return_std']:.1f} (T={horizon})" if ev is not None \
        and not math.isnan(ev) else "eval -"
    kept = "" if row.get("train/accepted") is None else \
        ("  kept" if row["train/accepted"] else "  undone (validation)")
    return (f"iter {row['iteration']}/{total}  {ev_txt}{kept}  rollout "
            f"{row['rollout/return_mean']:.1f}  search-policy {row['search/improvement_mean']:+.2f}"
            f"  KL {row['search/kl_mean']:.3f}  segments {row['search/segments']}"
            f"  {row['time/iteration_s']:.1f}s (rollout {row['time/rollout_s']:.1f}"
            f" search {row['time/search_s']:.1f} train {row['time/train_s']:.1f}"
            f" broadcast {row['time/broadcast_s']:.2f} eval {row['time/eval_s']:.1f})")


# ---------------------------------------------------------------- what a run says before it starts
def banner_lines(c, logdir, start_iteration: int, resume_from) -> list[str]:
    """What the run is (``c``: its ``Config``), before anything slow starts."""
    init = c.policy.init or "a fresh network (no --init)"
    state = (f"resuming from iteration {start_iteration} (checkpoint {resume_from})"
             if resume_from is not None else "a new run")
    trust = f", trust region {c.train.kl_coef:g}" if c.train.kl_coef else ""
    kept = ""
    if c.validation.episodes and c.validation.mode == "paired":
        kept = (f"; updates kept if better than the policy in use by >= "
                f"{c.validation.z:g} standard errors on {c.validation.episodes} "
                "fresh validation episodes")
    elif c.validation.episodes:
        kept = (f"; updates kept if {c.validation.episodes} fixed validation "
                "episodes do no worse than the best kept")
    return [
        f"POLISH on {c.env.id}: T = {c.env.max_episode_steps} steps, t = "
        f"{c.algo.segment_length}, {c.algo.rollouts} rollout(s) per iteration, "
        f"{c.algo.iterations} iterations; {state}",
        f"  search: K = {c.search.num_actions} actions, {c.search.simulations} simulations "
        f"per step; target: {c.train.target} weights ({c.train.target_form}){trust}{kept}",
        f"  initial policy: {init}",
        f"  log directory: {logdir}  (tensorboard --logdir {logdir})"]


def cluster_line(run, cpus: int, workers: int, rollout_workers: int) -> str:
    """Where the run's actors are (``run``: its ``RunConfig``; ``cpus``: the cluster's)."""
    where = f"the Ray cluster at {run.address}" if run.address else "a local Ray instance"
    share = ""
    if cpus and workers > cpus:
        share = (f"; {workers} MCTS workers time-share {cpus} CPUs, so expect about "
                 f"{cpus}x, not {workers}x, one worker's speed")
    return (f"  Ray: {workers} MCTS workers, {rollout_workers} rollout worker(s) and the "
            f"learner on {where} with {cpus} CPUs{share}")
