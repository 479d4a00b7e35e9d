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

from polish_dist import metric_keys as mk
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


@dataclass(frozen=True)
class IterationTimes:
    """When each phase of an iteration ended (``time.perf_counter``), as the driver saw it."""

    began: float
    search_done: float
    train_began: float
    train_done: float
    broadcast_done: float
    validated: float
    eval_done: float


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
    trajectories = list(collected.trajectories.values())
    versions = {tr.policy_version for tr in trajectories}
    assert len(versions) == 1, versions  # one iteration's rollouts share their weights
    row = iteration_metrics(it, trajectories, summaries, train, ev, verdict, previous,
                            versions.pop())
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
        mk.SEARCH_CALLS: sched.calls,
        # the driver's serial work: its busy share of the search phase, and of that the time
        # spent submitting calls and reading their summaries
        mk.SEARCH_DRIVER_BUSY_SHARE: collected.driver_busy_s / search_s if search_s > 0 else None,
        mk.SEARCH_DRIVER_CALL_S: sched.driver_s,
        mk.SEARCH_RETRIES: sched.retries,
        mk.SEARCH_TIMEOUTS: sched.timeouts,
        mk.SEARCH_WORKER_FAILURES: sched.worker_failures,
        mk.TIME_ROLLOUT_S: rollout_s, mk.TIME_SEARCH_S: search_s, mk.TIME_TRAIN_S: train_s,
        mk.TIME_BROADCAST_S: broadcast_s, mk.TIME_HANDOFF_S: handoff_s,
        mk.TIME_VALIDATION_S: tm.validated - tm.broadcast_done,
        mk.TIME_EVAL_S: tm.eval_done - tm.validated,
        mk.TIME_ITERATION_S: iteration_s,
        mk.TIME_IDEAL_ROLLOUT_SEARCH_S: ideal,
        mk.TIME_RAY_OVERHEAD_S: ray_overhead,
        mk.TIME_SEARCH_OVERHEAD_S: search_overhead,  # its part in the rollout + search phase
        mk.TIME_RAY_OVERHEAD_SHARE: ray_overhead / iteration_s if iteration_s > 0 else None,
        mk.TIME_SEGMENT_MEAN_S: float(seg_seconds.mean()),
        mk.TIME_SEGMENT_MAX_S: float(seg_seconds.max()),
        mk.TIME_SEGMENT_P50_S: float(np.median(seg_seconds)),
        mk.TIME_SEGMENT_TOTAL_S: float(seg_seconds.sum()),
        # training wall-clock so far (evaluations excluded); run_clock: everything
        mk.TIME_WALL_CLOCK_S: wall_clock_s,
        mk.TIME_RUN_CLOCK_S: run_clock_s,
    })
    extra = {mk.SEGMENTS_SECONDS: [round(float(x), 6) for x in seg_seconds],
             mk.SEGMENTS_RELEASE: [round(float(x), 6) for x in release],
             mk.SEGMENTS_WORKER: [o.worker for o in collected.outcomes],
             # when each segment's search began and ended on its worker (Unix time): where a
             # worker waited between its segments
             mk.SEGMENTS_RECEIVED: [round(s.received, 6) for s in summaries],
             mk.SEGMENTS_FINISHED: [round(s.finished, 6) for s in summaries]}
    return row, extra


def best_iteration(history: list[dict]) -> int | None:
    """The iteration (>= 1: one with a checkpoint) with the highest evaluation return."""
    scored = [(r[mk.EVAL_RETURN_MEAN], r["iteration"]) for r in history
              if r.get("iteration", 0) >= 1 and r.get(mk.EVAL_RETURN_MEAN) is not None
              and math.isfinite(r[mk.EVAL_RETURN_MEAN])]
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
    ev = row.get(mk.EVAL_RETURN_MEAN)
    ev_txt = f"eval {ev:.1f} ± {row[mk.EVAL_RETURN_STD]:.1f} (T={horizon})" if ev is not None \
        and not math.isnan(ev) else "eval -"
    kept = "" if row.get(mk.TRAIN_ACCEPTED) is None else \
        ("  kept" if row[mk.TRAIN_ACCEPTED] else "  undone (validation)")
    if row.get(mk.TRAIN_UNCHANGED):
        kept = "  unchanged (the fit kept the policy in use: not validated)"
    kl = row[mk.SEARCH_KL_MEAN]
    kl_txt = "-" if math.isnan(kl) else f"{kl:.3f}"  # (one candidate: no target spread)
    return (f"iter {row['iteration']}/{total}  {ev_txt}{kept}  rollout "
            f"{row[mk.ROLLOUT_RETURN_MEAN]:.1f} (v{row[mk.ROLLOUT_POLICY_VERSION]})  search-policy "
            f"{row[mk.SEARCH_IMPROVEMENT_MEAN]:+.2f}"
            f"  KL {kl_txt}  segments {row[mk.SEARCH_SEGMENTS]}"
            f"  {row[mk.TIME_ITERATION_S]:.1f}s (rollout {row[mk.TIME_ROLLOUT_S]:.1f}"
            f" search {row[mk.TIME_SEARCH_S]:.1f} train {row[mk.TIME_TRAIN_S]:.1f}"
            f" broadcast {row[mk.TIME_BROADCAST_S]:.2f} eval {row[mk.TIME_EVAL_S]:.1f})")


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
        if c.validation.confirm_episodes:
            kept += f" and again with {c.validation.confirm_episodes} more"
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
