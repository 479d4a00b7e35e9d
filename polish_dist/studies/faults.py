"""Fault-recovery figures: each fault injected into a small real run, beside the same run
undisturbed (same seed). Prints, per fault: whether the run finished, whether its final weights
equal the undisturbed run's (no data lost or duplicated), the extra wall-clock of the iteration
the fault hit (the time to recover), and the retries it took.
"""

from __future__ import annotations

import io
import signal
import tempfile
import time
from pathlib import Path

import numpy as np

from polish_dist.config import Config, from_dict
from polish_dist.metrics import Display

BASE = {
    "env": {"id": "Hopper-v5", "max_episode_steps": 40},
    "algo": {"iterations": 2, "segment_length": 8, "rollouts": 2},
    "search": {"num_actions": 16, "simulations": 8},
    "train": {"epochs": 2, "batch_size": 64},
    "eval": {"episodes": 1},
    "run": {"workers": 2},
    "fault_tolerance": {"segment_timeout_s": 3.0},
}


def _config(logdir: Path, **overrides) -> Config:
    cfg = from_dict({k: dict(v) for k, v in BASE.items()}).replace(
        **{"run.logdir": str(logdir)})
    return cfg.replace(**overrides) if overrides else cfg


def _weights(logdir):
    import torch

    from polish_dist.checkpoint import latest_checkpoint, read_checkpoint

    files = read_checkpoint(latest_checkpoint(Path(logdir) / "checkpoints"))
    return torch.load(io.BytesIO(files["learner.pt"]), weights_only=False)["weights"]


def _same(a, b) -> bool:
    wa, wb = _weights(a), _weights(b)
    return wa.keys() == wb.keys() and all(np.array_equal(wa[k], wb[k]) for k in wa)


def _row(name, what, faulty, ref, iteration, fired) -> dict:
    f, r = faulty.history[iteration], ref.history[iteration]
    return {"fault": name, "injected": bool(fired), "what the system did": what,
            "finished": faulty.finished,
            "same weights as undisturbed": _same(faulty.logdir, ref.logdir),
            "rows": f["train/dataset_size"], "rows undisturbed": r["train/dataset_size"],
            "recovery_s": f["time/iteration_s"] - r["time/iteration_s"],
            "retries": f.get("search/retries", 0), "timeouts": f.get("search/timeouts", 0)}


def run_faults(display: Display | None = None) -> list[dict]:
    import ray

    from polish_dist.api import train
    from polish_dist.testing.live_faults import KillLearner, KillRolloutWorker, SignalBusyWorker

    display = display or Display()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ray.init(address="local", num_cpus=2, include_dashboard=False, configure_logging=False)
        try:
            def pair(name, callback, **overrides):
                ref = train(_config(tmp / f"{name}-ref", **overrides), display=False)
                faulty = train(_config(tmp / name, **overrides), display=False,
                               callbacks=[callback])
                return faulty, ref

            cb = SignalBusyWorker()
            f, r = pair("worker", cb)
            rows.append(_row("MCTS worker process killed (SIGKILL) mid-iteration",
                             "lost calls re-run on the other worker; the actor restarts", f, r,
                             1, cb.fired_at))
            cb = SignalBusyWorker(sig=signal.SIGSTOP)
            f, r = pair("hang", cb)
            rows.append(_row("segment hangs (worker SIGSTOPped), deadline 3 s",
                             "worker killed and restarted at the deadline; segment re-run "
                             "elsewhere", f, r, 1, cb.fired_at))
            cb = KillRolloutWorker()
            f, r = pair("rollout", cb, **{"env.emulate_step_s": 0.002})
            rows.append(_row("rollout worker killed during the rollout (emulated 2 ms steps)",
                             "trajectory rolled out again, same seed; segments already handed "
                             "out kept", f, r, 1, cb.fired))
            cb = KillLearner(iteration=2)
            f, r = pair("learner", cb)
            rows.append(_row("learner killed as training starts (iteration 2)",
                             "learner restarts, restored from the iteration-1 checkpoint, "
                             "trains again on the same data", f, r, 2, cb.fired))
        finally:
            ray.shutdown()
        rows.append(_node_removed(tmp, display))
    for row in rows:
        display.line(f"{row['fault']}: finished={row['finished']}, same weights="
                     f"{row['same weights as undisturbed']}, recovery "
                     f"{row['recovery_s']:+.1f}s, retries {row['retries']}")
    return rows


def _node_removed(tmp: Path, display: Display) -> dict:
    from polish_dist.api import train
    from polish_dist.distributed.cluster import emulated_cluster
    from polish_dist.testing.live_faults import RemoveBusyNode

    with emulated_cluster(2, 2, fast_failure_detection=True) as (cluster, nodes):
        over = {"run.address": cluster.address}
        ref = train(_config(tmp / "node-ref", **over), display=False)
        cb = RemoveBusyNode(cluster, nodes)
        began = time.time()
        faulty = train(_config(tmp / "node", **over), display=False, callbacks=[cb])
        display.line(f"node removal run took {time.time() - began:.1f}s")
        return _row("worker node removed mid-iteration (3 Ray nodes, health check 0.5 s x 3)",
                    "its actors restart on the surviving node; lost calls re-run", faulty, ref,
                    1, cb.removed)


def format_rows(rows: list[dict]) -> str:
    lines = ["| fault | what the system did | finished | same weights as undisturbed | "
             "dataset rows (undisturbed) | time to recover | calls re-run |",
             "| --- | --- | --- | --- | ---: | ---: | ---: |"]
    for r in rows:
        lines.append(f"| {r['fault']} | {r['what the system did']} | {r['finished']} | "
                     f"{r['same weights as undisturbed']} | {r['rows']} ({r['rows undisturbed']})"
                     f" | {r['recovery_s']:+.1f} s | {r['retries']} |")
    return "\n".join(lines) + "\n"
