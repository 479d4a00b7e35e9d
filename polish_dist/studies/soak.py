"""The soak: a long run on an emulated 32-worker cluster with faults of every kind injected
together on a schedule drawn from a seed, beside the same run undisturbed.

It must finish with the undisturbed run's weights (bit for bit), the same segments in every
iteration (none lost, none counted twice: every iteration's dataset the same size), and it
reports the wall-clock the faults cost.
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from polish_dist import metric_keys as mk
from polish_dist.config import Config, from_dict
from polish_dist.metrics import Display


@dataclass
class SoakSpec:
    workers: int = 32
    nodes: int = 4  # worker nodes of the emulated cluster (plus a head with no workers)
    minutes: float = 10.0  # how long the undisturbed run should take, at least
    seed: int = 0  # the fault schedule's (the runs' own seed is fixed)
    kills: int = 3
    hangs: int = 1
    node_removals: int = 1
    emulate_step_s: float = 0.002  # the emulated physics step
    segment_timeout_s: float = 20.0  # how soon a hung segment is found
    iterations: int | None = None  # default: enough for ``minutes``, from a timed iteration
    episode_steps: int = 200  # T (episodes never terminate: every iteration has its segments)
    rollouts: int = 4


def soak_config(spec: SoakSpec, logdir: Path, iterations: int, address: str) -> Config:
    return from_dict({
        "env": {"id": "Hopper-v5", "max_episode_steps": spec.episode_steps,
                "kwargs": {"terminate_when_unhealthy": False},
                "emulate_step_s": spec.emulate_step_s},
        "algo": {"iterations": iterations, "segment_length": 8, "rollouts": spec.rollouts},
        "validation": {"episodes": 4},
        "search": {"num_actions": 16, "simulations": 8},
        "train": {"epochs": 2, "batch_size": 256},
        "eval": {"episodes": 2},
        "run": {"workers": spec.workers, "logdir": str(logdir), "address": address,
                "keep_checkpoints": 1},
        "fault_tolerance": {"segment_timeout_s": spec.segment_timeout_s, "max_retries": 5},
    })


def run_soak(spec: SoakSpec, display: Display | None = None) -> dict:
    from polish_dist.api import train
    from polish_dist.distributed.cluster import emulated_cluster
    from polish_dist.testing.live_faults import FaultSchedule
    from polish_dist.studies.faults import same_weights

    display = display or Display()
    per_node = math.ceil(spec.workers / spec.nodes)
    with emulated_cluster(spec.nodes, per_node, fast_failure_detection=True) as (cluster, nodes):
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            iterations = spec.iterations
            if iterations is None:  # time one iteration, undisturbed, to size the runs
                probe = train(soak_config(spec, tmp / "probe", 1, cluster.address),
                              display=False)
                per_iteration = probe.history[-1][mk.TIME_ITERATION_S]
                iterations = max(3, math.ceil(spec.minutes * 60 / per_iteration))
                display.line(f"[soak] one iteration takes {per_iteration:.1f}s: "
                             f"{iterations} iterations for {spec.minutes:g} min")
            began = time.perf_counter()
            ref = train(soak_config(spec, tmp / "ref", iterations, cluster.address),
                        display=False)
            ref_s = time.perf_counter() - began
            display.line(f"[soak] undisturbed: {iterations} iterations in {ref_s:.0f}s")
            schedule = FaultSchedule(spec.seed, iterations, spec.kills, spec.hangs,
                                     spec.node_removals, cluster, nodes, per_node,
                                     segments_per_iteration=ref.history[1][mk.SEARCH_SEGMENTS])
            planned = list(schedule.plan)
            began = time.perf_counter()
            faulty = train(soak_config(spec, tmp / "faulty", iterations, cluster.address),
                           display=False, callbacks=[schedule])
            faulty_s = time.perf_counter() - began
            display.line(f"[soak] with faults: {faulty_s:.0f}s; fired {schedule.fired}")
            rows_ref = [r[mk.TRAIN_DATASET_SIZE] for r in ref.history[1:]]
            rows_faulty = [r[mk.TRAIN_DATASET_SIZE] for r in faulty.history[1:]]
            return {
                "workers": spec.workers, "nodes": spec.nodes, "iterations": iterations,
                "seed": spec.seed, "planned": planned, "fired": schedule.fired,
                "finished": faulty.finished,
                "same_weights": same_weights(faulty.logdir, ref.logdir),
                "same_segments_every_iteration": rows_ref == rows_faulty and [
                    r[mk.SEARCH_SEGMENTS] for r in ref.history[1:]] == [
                    r[mk.SEARCH_SEGMENTS] for r in faulty.history[1:]],
                "segments": sum(r[mk.SEARCH_SEGMENTS] for r in faulty.history[1:]),
                "retries": sum(r.get(mk.SEARCH_RETRIES, 0) for r in faulty.history[1:]),
                "timeouts": sum(r.get(mk.SEARCH_TIMEOUTS, 0) for r in faulty.history[1:]),
                "undisturbed_s": ref_s, "faulty_s": faulty_s, "time_lost_s": faulty_s - ref_s,
            }


def format_soak(r: dict) -> str:
    kinds = ", ".join(f"{k} at iteration {it} after {d} segments ({t:.0f}s)"
                      for it, d, k, _, t in r["fired"])
    return "\n".join([
        "| what | value |", "| --- | --- |",
        f"| cluster | {r['workers']} MCTS workers on {r['nodes']} emulated nodes |",
        f"| run | {r['iterations']} iterations, {r['segments']} segments |",
        f"| faults (schedule seed {r['seed']}) | {kinds or 'none fired'} |",
        f"| finished | {r['finished']} |",
        f"| same weights as the undisturbed run | {r['same_weights']} |",
        f"| same segments in every iteration (none lost, none twice) | "
        f"{r['same_segments_every_iteration']} |",
        f"| calls re-run / deadlines hit | {r['retries']} / {r['timeouts']} |",
        f"| wall-clock undisturbed / with faults | {r['undisturbed_s']:.0f} s / "
        f"{r['faulty_s']:.0f} s |",
        f"| time lost to the faults | {r['time_lost_s']:+.0f} s |",
    ]) + "\n"
