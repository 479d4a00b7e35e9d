"""Faults injected into a live run through its callbacks: a worker killed or hung, the learner
or a rollout worker killed, a node removed, or all of them on a drawn schedule (the reliability
tests, ``polish-dist bench faults`` and the soak use them)."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import ray

from polish_dist.distributed.callbacks import ROLES, Callback


def _busy_worker(driver, exclude=()) -> int | None:
    """An MCTS worker with a call whose result isn't back yet (so a fault there loses it)."""

    calls = list(driver.pipeline.scheduler.calls.values())
    if not calls:
        return None
    _, pending = ray.wait([c.summary_ref for c in calls], num_returns=len(calls), timeout=0)
    pending = set(pending)
    busy = sorted({c.worker for c in calls if c.summary_ref in pending} - set(exclude))
    return busy[0] if busy else None


class _KnowsWorkers(Callback):
    """Asks each MCTS worker for its pid and node before the run (asking later would queue
    behind its segment calls, which run in order)."""

    def on_start(self, driver):
        self.pids = ray.get([w.pid.remote() for w in driver.mcts.actors], timeout=60)
        self.nodes = ray.get([w.node_id.remote() for w in driver.mcts.actors], timeout=60)


class SignalBusyWorker(_KnowsWorkers):
    """Sends ``sig`` to the process of an MCTS worker with calls in flight, once, after
    ``after`` segments of ``iteration`` are done. SIGKILL: a dead worker; SIGSTOP: a hung one."""

    def __init__(self, iteration: int = 1, sig=signal.SIGKILL, after: int = 1):
        self.iteration, self.sig, self.after = iteration, sig, after
        self.fired_at = None

    def on_search_progress(self, driver, iteration, done, total):
        if self.fired_at is not None or iteration != self.iteration or done < self.after:
            return
        index = _busy_worker(driver)
        if index is None:
            return
        os.kill(self.pids[index], self.sig)
        self.fired_at = done


class KillRolloutWorker(Callback):
    """SIGKILLs the first rollout worker right after the iteration's rollouts were submitted."""

    def __init__(self, iteration: int = 1):
        self.iteration, self.fired = iteration, False

    def on_start(self, driver):
        self.pid = ray.get(driver.rollouts[0].pid.remote(), timeout=30)

    def on_rollouts_submitted(self, driver, iteration):
        if iteration == self.iteration and not self.fired:
            os.kill(self.pid, signal.SIGKILL)
            self.fired = True


class KillLearner(Callback):
    """SIGKILLs the learner in iteration ``iteration``: as its training starts (``during =
    "train"``), while the search runs and the learner has nothing to do (``"search"``: Ray
    restarts it before the training call arrives, which then meets a fresh incarnation), or
    before anything of it, as the iteration before it ends (``"between"``: the iteration's
    first learner call, ``algo.rollout_policy: candidate``'s publish, meets the loss)."""

    def __init__(self, iteration: int = 2, during: str = "train"):
        self.iteration, self.during, self.fired = iteration, during, False

    def on_start(self, driver):
        self.pid = ray.get(driver.learner.actor.pid.remote(), timeout=30)

    def _kill(self, iteration):
        if iteration == self.iteration and not self.fired:
            os.kill(self.pid, signal.SIGKILL)
            self.fired = True

    def on_search_progress(self, driver, iteration, done, total):
        if self.during == "search" and done >= 1 and not self.fired:
            self._kill(iteration)
            while self.fired:  # until Ray has it back, so the next call meets the new one
                try:
                    if ray.get(driver.learner.actor.pid.remote(), timeout=30) != self.pid:
                        return
                except ray.exceptions.RayActorError:
                    time.sleep(0.2)

    def on_train_start(self, driver, iteration):
        if self.during == "train":
            self._kill(iteration)

    def on_iteration_end(self, driver, iteration, row):
        if self.during == "between":
            self._kill(iteration + 1)


class RemoveBusyNode(_KnowsWorkers):
    """Removes (``ray.cluster_utils.Cluster.remove_node``) the node of a busy MCTS worker."""

    def __init__(self, cluster, nodes, iteration: int = 1):
        self.cluster, self.cluster_nodes, self.iteration = cluster, nodes, iteration
        self.removed = None

    def on_search_progress(self, driver, iteration, done, total):
        if self.removed is not None or iteration != self.iteration or done < 1:
            return
        index = _busy_worker(driver)
        if index is None:
            return
        node_id = self.nodes[index]
        (node,) = [n for n in self.cluster_nodes if n.node_id == node_id]
        self.cluster.remove_node(node)
        self.removed = node_id


# ---------------------------------------------------------------------- faults on a schedule
class FaultSchedule(_KnowsWorkers):
    """Faults of several kinds, together, at times drawn from ``seed``: in iteration i, once
    a drawn number of its segments are done, one of

    - ``kill``: an MCTS worker with calls in flight is killed (``ray.kill``; Ray restarts it);
    - ``hang``: an MCTS worker with calls in flight stops (SIGSTOP; the segment deadline must
      find it, kill it and run its segment again elsewhere);
    - ``node``: the node of a busy MCTS worker is removed from the ``Cluster`` (its actors die
      and restart elsewhere), and a fresh node of the same size joins, as an autoscaler would.

    ``fired`` lists what happened: (iteration, segments done, kind, worker index, seconds
    since the run started)."""

    KINDS = ("kill", "hang", "node")

    def __init__(self, seed: int, iterations: int, kills: int = 3, hangs: int = 1,
                 nodes: int = 1, cluster=None, cluster_nodes=None, node_cpus: int = 0,
                 segments_per_iteration: int = 10):
        rng = np.random.default_rng(seed)
        kinds = ["kill"] * kills + ["hang"] * hangs + ["node"] * (nodes if cluster else 0)
        # distinct iterations (from the second on, so iteration 1 shows the undisturbed pace)
        its = sorted(rng.choice(range(2, iterations + 1), size=len(kinds), replace=False))
        order = rng.permutation(len(kinds))
        self.plan = [(int(it), int(rng.integers(1, max(2, segments_per_iteration // 2))),
                      kinds[k]) for it, k in zip(its, order)]
        self.cluster, self.cluster_nodes, self.node_cpus = cluster, list(cluster_nodes or []), \
            node_cpus
        self.fired: list[tuple] = []
        self.stopped: set[int] = set()  # workers SIGSTOPped (their old pid is gone after)
        self.killed: set[int] = set()  # workers restarted (their pid at start is stale)
        self.began = time.time()

    def on_start(self, driver):
        super().on_start(driver)
        self.began = time.time()

    def on_search_progress(self, driver, iteration, done, total):
        for i, (it, after, kind) in enumerate(self.plan):
            if it != iteration or done < after:
                continue
            # (a hang needs the pid from the start: not a worker restarted since)
            index = _busy_worker(driver, self.killed if kind == "hang" else ())
            if index is None:
                return
            self._fire(driver, kind, index)
            self.fired.append((iteration, done, kind, index, time.time() - self.began))
            del self.plan[i]
            return

    def _fire(self, driver, kind: str, index: int) -> None:
        if kind == "kill":
            ray.kill(driver.mcts[index], no_restart=False)
            self.killed.add(index)
        elif kind == "hang":
            os.kill(self.pids[index], signal.SIGSTOP)
            self.stopped.add(index)
            self.killed.add(index)  # the deadline restarts it with a new pid
        else:
            node_id = self.nodes[index]
            (node,) = [n for n in self.cluster_nodes if n.node_id == node_id]
            self.cluster.remove_node(node)
            self.cluster_nodes.remove(node)
            self.cluster_nodes.append(self.cluster.add_node(num_cpus=self.node_cpus))
            # every worker that lived there restarts elsewhere, with a new pid
            self.killed |= {i for i, n in enumerate(self.nodes) if n == node_id}


# ---------------------------------------------------------------------- a kill at a named moment
def _role_actors(driver, role: str) -> list:
    return {"MCTS worker": driver.mcts.actors, "rollout worker": driver.rollouts.actors,
            "learner": [driver.learner.actor]}[role]


class KillAtPhase(Callback):
    """Kills one process of each of ``roles`` once, at the start of ``phase``
    (``callbacks.PHASES``) of ``iteration`` (None: the first time the phase comes), found by
    the run's own hook rather than by timing.

    SIGKILL to the process, its pid asked for at the run's start, when every actor is idle
    (asked later, the question would queue behind a busy worker's call). During "start-up"
    the actors are still being constructed and have no pid to ask for: they are killed
    through Ray (``ray.kill``, which restarts them). In "search" the MCTS worker killed is
    one with a call in flight. ``fired``: [(phase, iteration, role, pid or None, seconds
    since the hook was made)], once it fired."""

    def __init__(self, roles, phase: str, iteration: int | None = None):
        from polish_dist.distributed.callbacks import PHASES

        self.roles = (roles,) if isinstance(roles, str) else tuple(roles)
        for role in self.roles:
            if role not in ROLES:
                raise ValueError(f"role {role!r}: one of {ROLES}")
        if phase not in PHASES:
            raise ValueError(f"phase {phase!r}: one of {PHASES}")
        self.phase, self.iteration = phase, iteration
        self.fired: list[tuple] = []
        self.began = time.time()
        self.pids: dict[str, list[int]] = {}

    def on_start(self, driver):
        self.pids = {role: ray.get([a.pid.remote() for a in _role_actors(driver, role)],
                                   timeout=120) for role in self.roles}

    def on_phase(self, driver, phase, iteration):
        if self.fired or phase != self.phase or (
                self.iteration is not None and iteration != self.iteration):
            return
        for role in self.roles:
            self.fired.append((phase, iteration, role, kill_one(driver, role, phase,
                                                                 self.pids.get(role)),
                               time.time() - self.began))


def kill_one(driver, role: str, phase: str, pids: list[int] | None) -> int | None:
    """Kill one process of ``role`` now (see ``KillAtPhase``); returns its pid (None: killed
    through Ray)."""
    actors = _role_actors(driver, role)
    index = 0
    if role == "MCTS worker" and phase == "search":
        index = _busy_worker(driver) or 0  # (the first call already back: any worker will do)
    if pids is None:
        ray.kill(actors[index], no_restart=False)
        return None
    os.kill(pids[index], signal.SIGKILL)
    return pids[index]


class RandomKills(Callback):
    """Kills at moments drawn from ``seed``: ``kills`` times, a process of a drawn role at the
    start of a drawn phase of a drawn iteration (start-up and warm-up: the run's first), each
    through Ray (``ray.kill``: no pid to keep track of as killed actors come back as new
    processes; ``KillAtPhase`` sends SIGKILL). ``plan``: what is drawn, as (iteration, phase,
    role); ``fired``: what happened, as ``KillAtPhase``'s."""

    def __init__(self, seed: int, iterations: int, kills: int = 3, first_iteration: int = 1):
        from polish_dist.distributed.callbacks import PHASES

        rng = np.random.default_rng(seed)
        self.plan = []
        for _ in range(kills):
            phase = PHASES[int(rng.integers(len(PHASES)))]
            it = first_iteration if phase in ("start-up", "warm-up") else int(
                rng.integers(first_iteration, iterations + 1))
            self.plan.append((it, phase, ROLES[int(rng.integers(len(ROLES)))]))
        self.fired: list[tuple] = []
        self.began = time.time()

    def on_phase(self, driver, phase, iteration):
        for item in [p for p in self.plan if p[:2] == (iteration, phase)]:
            self.plan.remove(item)
            self.fired.append((phase, iteration, item[2],
                               kill_one(driver, item[2], phase, None), time.time() - self.began))
