"""Fault-recovery figures: each fault injected into a small real run, beside the same run
undisturbed (same seed). Prints, per fault: whether the run finished, whether its final weights
equal the undisturbed run's (no data lost or duplicated), the extra wall-clock of the iteration
the fault hit (the time to recover), and the retries it took.

``run_phase_faults``: a process of each role killed at the start of each phase of a run
(``callbacks.PHASES``), one kill a run; ``run_random_faults``: kills at drawn moments.
"""

from __future__ import annotations

import io
import signal
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from polish_dist import metric_keys as mk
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


def same_weights(a, b) -> bool:
    """Whether two runs' newest checkpoints hold bit-identical weights."""
    wa, wb = _weights(a), _weights(b)
    return wa.keys() == wb.keys() and all(np.array_equal(wa[k], wb[k]) for k in wa)


def _row(name, what, faulty, ref, iteration, fired) -> dict:
    f, r = faulty.history[iteration], ref.history[iteration]
    return {"fault": name, "injected": bool(fired), "what the system did": what,
            "finished": faulty.finished,
            "same weights as undisturbed": same_weights(faulty.logdir, ref.logdir),
            "rows": f[mk.TRAIN_DATASET_SIZE], "rows undisturbed": r[mk.TRAIN_DATASET_SIZE],
            "recovery_s": f[mk.TIME_ITERATION_S] - r[mk.TIME_ITERATION_S],
            "retries": f.get(mk.SEARCH_RETRIES, 0), "timeouts": f.get(mk.SEARCH_TIMEOUTS, 0)}


def run_faults(display: Display | None = None) -> list[dict]:
    from polish_dist.api import train
    from polish_dist.distributed.cluster import ray_session
    from polish_dist.testing.live_faults import KillLearner, KillRolloutWorker, SignalBusyWorker

    display = display or Display()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        with ray_session(num_cpus=2):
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


# ---------------------------------------------------------------------- a kill at every moment
# The kill benchmarks' run: the base one without its 3 s segment deadline (which is for the hang
# row; on a loaded machine healthy segments would pass it too, and nothing here hangs).
KILLS = {"fault_tolerance.segment_timeout_s": 120.0}


@contextmanager
def _beside_undisturbed(config: Config | None):
    """A local Ray, the two-iteration run to disturb and its undisturbed result: yields
    (run(logdir name, callbacks) -> the disturbed run's outcome fields, ...)."""
    from polish_dist.api import train
    from polish_dist.distributed.cluster import ray_session

    with tempfile.TemporaryDirectory() as tmp, ray_session(num_cpus=2):
        tmp = Path(tmp)
        cfg = (config or _config(tmp, **KILLS)).replace(**{"algo.iterations": 2})
        ref = train(cfg.replace(**{"run.logdir": str(tmp / "ref")}), display=False)

        def run(name: str, callbacks: list) -> tuple:
            out = train(cfg.replace(**{"run.logdir": str(tmp / name)}), display=False,
                        callbacks=callbacks)
            return out, {"finished": out.finished,
                         "same weights as undisturbed": same_weights(out.logdir, ref.logdir),
                         "recovery_s": out.final[mk.TIME_RUN_CLOCK_S]
                         - ref.final[mk.TIME_RUN_CLOCK_S]}

        yield run


def run_phase_faults(phases=None, roles=None, config: Config | None = None,
                     display: Display | None = None) -> list[dict]:
    """For each phase and role, a two-iteration run with one process of that role killed
    (SIGKILL) at the start of that phase of iteration 1, beside the run undisturbed. The time
    to recover is the whole run's extra wall-clock (start-up included, so that kills in
    start-up and warm-up count too); it carries this machine's noise, about a second."""
    from polish_dist.distributed.callbacks import PHASES, ROLES
    from polish_dist.testing.live_faults import KillAtPhase

    display = display or Display()
    phases, roles = list(phases or PHASES), list(roles or ROLES)
    rows = []
    with _beside_undisturbed(config) as disturbed:
        for phase in phases:
            for role in roles:
                killer = KillAtPhase(role, phase, iteration=1)
                run, outcome = disturbed(f"{phase}-{role}".replace(" ", "_"), [killer])
                row = {"phase": phase, "role": role, "killed": bool(killer.fired), **outcome,
                       "retries": sum(r.get(mk.SEARCH_RETRIES, 0) for r in run.history)}
                rows.append(row)
                display.line(f"{phase:11s} {role:15s} finished={row['finished']} same "
                             f"weights={row['same weights as undisturbed']} recovery "
                             f"{row['recovery_s']:+.1f}s")
    return rows


def format_phase_rows(rows: list[dict]) -> str:
    """Phases down, roles across: the time to recover where the run finished with the
    undisturbed weights, else what went wrong."""
    roles = list(dict.fromkeys(r["role"] for r in rows))
    lines = ["| phase | " + " | ".join(roles) + " |", "| --- |" + " ---: |" * len(roles)]
    for phase in dict.fromkeys(r["phase"] for r in rows):
        cells = []
        for role in roles:
            (r,) = [r for r in rows if r["phase"] == phase and r["role"] == role]
            ok = r["killed"] and r["finished"] and r["same weights as undisturbed"]
            cells.append(f"{r['recovery_s']:+.1f} s" if ok else
                         f"**failed** (killed {r['killed']}, finished {r['finished']}, same "
                         f"weights {r['same weights as undisturbed']})")
        lines.append(f"| {phase} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run_random_faults(runs: int, kills: int = 3, seed: int = 0, config: Config | None = None,
                      display: Display | None = None) -> list[dict]:
    """``runs`` two-iteration runs, each with ``kills`` kills at moments drawn from
    ``seed + run`` (``live_faults.RandomKills``), each beside the undisturbed run."""
    from polish_dist.testing.live_faults import RandomKills

    display = display or Display()
    rows = []
    with _beside_undisturbed(config) as disturbed:
        for i in range(runs):
            killer = RandomKills(seed + i, iterations=2, kills=kills)
            _, outcome = disturbed(f"run{i}", [killer])
            row = {"seed": seed + i, "kills": [f"{role} at {phase} of iteration {it}"
                                               for phase, it, role, _, _ in killer.fired],
                   **outcome}
            rows.append(row)
            display.line(f"seed {row['seed']}: {'; '.join(row['kills'])}: finished="
                         f"{row['finished']} same weights="
                         f"{row['same weights as undisturbed']} ({row['recovery_s']:+.1f}s)")
    return rows


def format_random_rows(rows: list[dict]) -> str:
    lines = ["| seed | kills | finished | same weights as undisturbed | extra time |",
             "| ---: | --- | --- | --- | ---: |"]
    for r in rows:
        lines.append(f"| {r['seed']} | {'; '.join(r['kills'])} | {r['finished']} | "
                     f"{r['same weights as undisturbed']} | {r['recovery_s']:+.1f} s |")
    return "\n".join(lines) + "\n"
