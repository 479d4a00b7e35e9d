"""The driver: Algorithm 1's iteration loop over Ray actors.

Per iteration: the rollout workers roll out the current policy; every t-th state becomes a
start state and its segment is handed to an MCTS worker as soon as the rollout reaches it
(pipelining; or after the whole rollout with ``run.pipeline: false``); results stream back
with ``ray.wait``; the learner trains on the segments in key order (never arrival order) and
publishes the new weights once through the object store; the rollout workers evaluate them;
the driver logs and writes a checkpoint.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from polish_dist.checkpoint import (latest_checkpoint, prune_checkpoints, read_checkpoint,
                                    write_checkpoint)
from polish_dist.config import Config, dump_config, from_dict
from polish_dist.errors import CheckpointError, PolishError
from polish_dist.metrics import Display, MetricsLog
from polish_dist.seeds import derive_seed

log = logging.getLogger("polish_dist")

RUN_FILE = "run.json"
CHECKPOINTS = "checkpoints"


class Callback:
    """Hooks into a run (logging elsewhere, monitoring, fault-injection tests). Every method
    is optional; each gets the driver, whose ``workers``, ``rollout_workers`` and ``learner``
    are the Ray actor handles."""

    def on_start(self, driver) -> None: ...

    def on_rollouts_submitted(self, driver, iteration: int) -> None: ...

    def on_search_progress(self, driver, iteration: int, done: int, total: int) -> None: ...

    def on_train_start(self, driver, iteration: int) -> None: ...

    def on_iteration_end(self, driver, iteration: int, row: dict) -> None: ...


@dataclass
class RunResult:
    logdir: Path
    history: list[dict] = field(default_factory=list)  # one dict per iteration (0: initial)
    checkpoint: Path | None = None
    finished: bool = False

    @property
    def final(self) -> dict:
        return self.history[-1] if self.history else {}


# ---------------------------------------------------------------------- log directory rules
def prepare_logdir(config: Config, resume: bool, overwrite: bool) -> tuple[Path, Path | None]:
    """Check the log directory before anything starts (read-only); returns (logdir, checkpoint
    to resume). With ``overwrite`` the old run is removed later, once every check has passed."""
    logdir = Path(config.run.logdir)
    has_run = _holds_run(logdir)
    if resume:
        if not has_run:
            raise PolishError(f"--resume: {logdir} holds no run to resume")
        ckpt = latest_checkpoint(logdir / CHECKPOINTS)
        if ckpt is None:
            raise CheckpointError(f"--resume: {logdir} has no complete checkpoint")
        return logdir, ckpt
    if has_run and not overwrite:
        raise PolishError(f"log directory {logdir} already holds a run; continue it "
                          "(--resume, or train(..., resume=True)), replace it (--overwrite, "
                          "or overwrite=True), or choose another (--logdir, or run.logdir)")
    return logdir, None


def _holds_run(logdir: Path) -> bool:
    return (logdir / RUN_FILE).is_file() or (logdir / CHECKPOINTS).is_dir()


def checkpoint_state(ckpt: Path) -> tuple[dict, dict]:
    files = read_checkpoint(ckpt)
    try:
        state = json.loads(files["state.json"])
    except (KeyError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {ckpt} has no readable state.json: {exc}") from None
    return files, state


# ---------------------------------------------------------------------- the driver
class Driver:
    def __init__(self, config: Config, resume: bool = False, overwrite: bool = False,
                 display: Display | None = None, workers: list | None = None,
                 rollout_workers: list | None = None, callbacks: list[Callback] = ()):
        """``workers`` / ``rollout_workers``: actors to reuse (benchmarks running many short
        runs of the same env); by default the driver starts its own."""
        self.display = display or Display()
        self.callbacks = list(callbacks)
        self.given_workers = workers
        self.given_rollout_workers = rollout_workers
        self.logdir, self.resume_from = prepare_logdir(config, resume, overwrite)
        self.start_iteration = 1
        self.history: list[dict] = []
        self.elapsed_before = 0.0  # wall-clock of the run before a resume
        self.train_clock_before = 0.0  # its training wall-clock (no start-up, no evaluations)
        self.files: dict | None = None
        self.started_ray = False
        self.accepted_validation: float | None = None  # validation return of the policy in use
        if self.resume_from is not None:
            self.files, state = checkpoint_state(self.resume_from)
            saved = from_dict(state["config"])
            config = _resume_config(saved, config)
            self.start_iteration = int(state["iteration"]) + 1
            self.history = list(state.get("history", []))
            self.elapsed_before = float(state.get("elapsed_s", 0.0))
            self.train_clock_before = float(state.get("train_clock_s", 0.0))
            self.accepted_validation = state.get("accepted_validation")
        self.config = config
        self._check_env_and_policy()
        self.overwrite = overwrite and self.resume_from is None

    def _check_env_and_policy(self) -> None:
        """Fail before Ray starts: the env id, the initial policy and its shapes."""
        from polish_dist.distributed.actors import make_env
        from polish_dist.algorithm.learning.learner import initial_policy

        env = make_env(self.config)
        if self.files is not None:
            from polish_dist.distributed.actors import _policy_from_bytes

            policy = _policy_from_bytes(self.files["policy.zip"],
                                        self.files.get("policy_vecnormalize.pkl"))
            policy.check_fits(env.obs_dim, env.act_dim, env.env_id)
        else:
            initial_policy(self.config, env)
        self.obs_dim, self.act_dim = env.obs_dim, env.act_dim

    # ------------------------------------------------------------------ actors
    def _start(self) -> None:
        import ray

        from polish_dist.distributed.actors import LearnerActor, RolloutWorker
        from polish_dist.distributed.cluster import connect
        from polish_dist.distributed.pool import mcts_workers

        c = self.config.run
        self.started_ray = connect(c.address, c.num_cpus)
        cfg = self.config
        self.workers = self.given_workers or mcts_workers(cfg, c.workers)
        restarts = {"max_restarts": -1, "max_task_retries": 0}
        # Rollouts and the learner run while the MCTS workers wait for them (or briefly beside
        # them, when pipelined), so they don't reserve CPUs of their own.
        self.rollout_workers = self.given_rollout_workers or [
            RolloutWorker.options(num_cpus=0, **restarts).remote(cfg)
            for _ in range(c.rollout_workers)]
        if self.files is not None:
            self.learner = LearnerActor.options(num_cpus=0, max_restarts=-1).remote(
                cfg, self.files["policy.zip"], self.files.get("policy_vecnormalize.pkl"))
            self._get(self.learner.restore.remote(self.files))
        else:
            self.learner = LearnerActor.options(num_cpus=0, max_restarts=-1).remote(cfg)
        # Wait until every actor is up (imports, env construction) before timing anything, and
        # let each MCTS worker build its numpy policy once (a one-step search).
        self._get([w.pid.remote() for w in self.workers + self.rollout_workers]
                  + [self.learner.pid.remote()])
        self._warm_up()

    def _warm_up(self) -> None:
        from polish_dist.distributed.actors import make_env

        env = make_env(self.config)
        env.reset(seed=0)
        start = env.snapshot()
        weights = self.learner.publish.remote()
        settings = self.config.search
        self._get([w.run_segment.options(num_returns=2).remote(
            start, weights, 1, settings, 0, (0, 0, 0))[0] for w in self.workers])

    def _emit(self, event: str, *args) -> None:
        for cb in self.callbacks:
            getattr(cb, event, lambda *a: None)(self, *args)

    def _get(self, refs, timeout: float | None = None, where: str = "a remote call"):
        """``ray.get`` that never waits forever (past the timeout the run stops, saying so) and
        turns an error raised inside an actor into a one-line ``PolishError``."""
        import ray

        from polish_dist.distributed.scheduler import raise_if_code_error

        timeout = timeout or self.config.run.call_timeout_s
        try:
            return ray.get(refs, timeout=timeout)
        except ray.exceptions.RayTaskError as exc:
            raise_if_code_error(exc, where)
            raise
        except ray.exceptions.GetTimeoutError:
            raise PolishError(f"a Ray call got no answer within run.call_timeout_s = "
                              f"{timeout:g}s; the run stops (its checkpoints are intact)") from None

    def _restart_worker(self, index: int) -> None:
        import ray

        ray.kill(self.workers[index], no_restart=False)

    # ------------------------------------------------------------------ the run
    def run(self) -> RunResult:
        c = self.config
        if self.start_iteration > c.algo.iterations:
            self.display.line(f"run in {self.logdir} already finished: {c.algo.iterations} "
                              f"iterations done (raise --iterations to continue it)")
            return RunResult(self.logdir, self.history, self.resume_from, finished=True)
        if self.overwrite and _holds_run(self.logdir):
            shutil.rmtree(self.logdir)  # only now: every check above has passed
        self.logdir.mkdir(parents=True, exist_ok=True)
        (self.logdir / "config.yaml").write_text(dump_config(c))
        if self.resume_from is None:
            (self.logdir / RUN_FILE).write_text(json.dumps(
                {"env": c.env.id, "created": time.time(), "obs_dim": self.obs_dim,
                 "act_dim": self.act_dim}, indent=1))
        purge = self.start_iteration if self.resume_from is not None else None
        self.metrics = MetricsLog(self.logdir, purge_step=purge)
        self.began = time.perf_counter()
        self.eval_total = 0.0
        try:
            self._banner()
            self._start()
            self._banner_cluster()
            self._emit("on_start")
            self.ready_at = time.perf_counter()
            self.weights_ref = self.learner.publish.remote()
            if self.resume_from is None:
                self._log_initial()
            checkpoint = self.resume_from
            for it in range(self.start_iteration, c.algo.iterations + 1):
                row = self.iteration(it)
                self.history.append(row)
                checkpoint = self._checkpoint(it)
                self._emit("on_iteration_end", it, row)
                self.display.line(_summary_line(row, c.algo.iterations,
                                                c.env.max_episode_steps))
            return RunResult(self.logdir, self.history, checkpoint, finished=True)
        finally:
            self.metrics.close()

    def _banner(self) -> None:
        """What this run is, before anything slow starts."""
        c = self.config
        init = c.policy.init or "a fresh network (no --init)"
        if self.resume_from is not None:
            state = (f"resuming from iteration {self.start_iteration} "
                     f"(checkpoint {self.resume_from})")
        else:
            state = "a new run"
        self.display.line(
            f"POLISH on {c.env.id}: T = {c.env.max_episode_steps} steps, t = "
            f"{c.algo.segment_length}, {c.algo.rollouts} rollout(s) per iteration, "
            f"{c.algo.iterations} iterations; {state}")
        self.display.line(
            f"  search: K = {c.search.num_actions} actions, {c.search.simulations} simulations "
            f"per step; target: {c.train.target} weights ({c.train.target_form})"
            f"{', trust region ' + format(c.train.kl_coef, 'g') if c.train.kl_coef else ''}")
        self.display.line(f"  initial policy: {init}")
        self.display.line(f"  log directory: {self.logdir}  (tensorboard --logdir "
                          f"{self.logdir})")

    def _banner_cluster(self) -> None:
        import ray

        c = self.config.run
        cpus = int(ray.cluster_resources().get("CPU", 0))
        where = f"the Ray cluster at {c.address}" if c.address else "a local Ray instance"
        share = ""
        if cpus and c.workers > cpus:
            share = (f"; {c.workers} MCTS workers time-share {cpus} CPUs, so expect about "
                     f"{cpus}x, not {c.workers}x, one worker's speed")
        self.display.line(f"  Ray: {c.workers} MCTS workers, {c.rollout_workers} rollout "
                          f"worker(s) and the learner on {where} with {cpus} CPUs{share}")

    def elapsed(self) -> float:
        return self.elapsed_before + (time.perf_counter() - self.began)

    def training_elapsed(self) -> float:
        """Wall-clock since the actors were up, evaluations excluded: what the figures compare
        across methods (PPO's clock likewise leaves out its start-up and evaluations)."""
        return self.train_clock_before + (time.perf_counter() - self.ready_at) - self.eval_total

    def _log_initial(self) -> None:
        """Iteration 0: the initial policy's evaluation, the start of every curve."""
        began = time.perf_counter()
        ev = self._evaluate(0)
        self.eval_total += time.perf_counter() - began
        if self.config.algo.validation_episodes:
            self.accepted_validation = self._episodes(
                self.weights_ref, self.config.algo.validation_episodes,
                self.config.algo.validation_seed, True)[0]
        row = {"iteration": 0, "eval/return_mean": ev[0], "eval/return_std": ev[1],
               "validation/return_mean": self.accepted_validation,
               "time/eval_s": time.perf_counter() - began, "time/wall_clock_s": 0.0,
               "time/run_clock_s": self.elapsed(), "env_steps/total": 0,
               "env_steps/search_total": 0}
        self.metrics.log(0, row)
        self.history.append(row)
        self.display.line(f"iter 0/{self.config.algo.iterations}  initial policy  eval "
                          f"{ev[0]:.1f} ± {ev[1]:.1f} (T={self.config.env.max_episode_steps}, "
                          f"{self.config.eval.episodes} episodes)")

    # ------------------------------------------------------------------ one iteration
    def iteration(self, it: int) -> dict:
        import ray

        from polish_dist.distributed.scheduler import (SegmentScheduler, SegmentTask,
                                                       raise_if_code_error)

        c = self.config
        t = c.algo.segment_length
        n = c.algo.rollouts
        began = time.perf_counter()
        sched = SegmentScheduler(self.workers, self.weights_ref, t, c.search,
                                 c.run.max_in_flight or 2 * len(self.workers),
                                 c.run.segment_timeout_s, c.run.max_retries,
                                 restart_worker=self._restart_worker)
        self.scheduler = sched  # the current iteration's, for callbacks and monitoring
        rollout_seeds = [derive_seed(c.run.seed, "rollout", it, j) for j in range(n)]
        trajectories: dict[int, dict] = {}

        def add_start(j: int, index: int, snap) -> None:
            sched.add(SegmentTask((it, j, index), snap,
                                  derive_seed(c.run.seed, "segment", it, j, index)))

        # -- rollouts (Line 3) and segments (Lines 6-14) ------------------------------------
        streams = {}  # generator -> trajectory index
        rollout_retries: dict[int, int] = {}
        rollout_done_at = None
        if c.run.pipeline:
            for j in range(n):
                w = self.rollout_workers[j % len(self.rollout_workers)]
                streams[w.rollout_stream.remote(self.weights_ref, t, rollout_seeds[j])] = j
        else:
            refs = [self.rollout_workers[j % len(self.rollout_workers)].rollout.remote(
                self.weights_ref, t, rollout_seeds[j]) for j in range(n)]
            for j, (starts, summary) in enumerate(self._get(refs)):
                trajectories[j] = summary
                for index, snap in enumerate(starts):
                    add_start(j, index, snap)
            rollout_done_at = time.perf_counter()
        self._emit("on_rollouts_submitted", it)
        search_began = time.perf_counter()
        to_prefetch, flushed_at = [], search_began
        while streams or sched.pending:
            wait_on = list(streams) + sched.refs()
            if not wait_on:  # everything queued is backing off while a worker restarts
                time.sleep(0.1)
                sched.tick()
                continue
            ready, _ = ray.wait(wait_on, num_returns=1, timeout=1.0)
            for ref in ready:
                if ref in streams:
                    j = streams[ref]
                    try:
                        item_ref = next(ref)
                        item = ray.get(item_ref, timeout=c.run.call_timeout_s)
                    except StopIteration:
                        del streams[ref]
                        continue
                    except ray.exceptions.RayError as exc:
                        raise_if_code_error(exc, f"rollout {j} of iteration {it}")
                        # The rollout worker died: roll out the same trajectory again (same
                        # seed, same start states; segments already handed out are kept).
                        rollout_retries[j] = rollout_retries.get(j, 0) + 1
                        if rollout_retries[j] > c.run.max_retries:
                            raise PolishError(f"rollout {j} of iteration {it} failed "
                                              f"{rollout_retries[j]} times ({type(exc).__name__})"
                                              f"; giving up (run.max_retries = "
                                              f"{c.run.max_retries})") from None
                        log.warning("rollout %d failed (%s); rolling it out again", j,
                                    type(exc).__name__)
                        del streams[ref]
                        w = self.rollout_workers[(j + 1) % len(self.rollout_workers)]
                        streams[w.rollout_stream.remote(self.weights_ref, t,
                                                         rollout_seeds[j])] = j
                        continue
                    if item[0] == "start":
                        add_start(j, item[1], item[2])
                    else:
                        trajectories[j] = item[1]
                        if len(trajectories) == n:
                            rollout_done_at = time.perf_counter()
                else:
                    to_prefetch += [o.data_ref for o in sched.handle_ready([ref])]
            # the finished segments' data moves to the learner now, behind the search, in
            # batches (at t = 1 there are thousands of segments: one call each would cost more
            # than it hides)
            if to_prefetch and (len(to_prefetch) >= 32 or not sched.pending
                                or time.perf_counter() - flushed_at > 0.05):
                self.learner.prefetch.remote(to_prefetch)
                to_prefetch, flushed_at = [], time.perf_counter()
            sched.tick()
            self._emit("on_search_progress", it, len(sched.done), len(sched.expected))
            self.display.status(_progress_line(it, c.algo.iterations, len(trajectories), n,
                                               len(sched.done), len(sched.expected),
                                               time.perf_counter() - search_began))
        search_done = time.perf_counter()
        keys = sorted(sched.done)
        outcomes = [sched.done[k] for k in keys]

        # -- training (Line 15) and publishing the new weights ------------------------------
        self.display.status(f"iter {it}/{c.algo.iterations}  training on {len(keys)} segments",
                            force=True)
        train_began = time.perf_counter()
        self._emit("on_train_start", it)
        rollout_data = None
        if c.train.ppo_coef > 0 or c.train.value_data != "search":
            rollout_data = [trajectories[j]["data"] for j in sorted(trajectories)]
        stats = self._train([o.data_ref for o in outcomes], it, rollout_data)
        train_done = time.perf_counter()
        candidate = self.learner.publish.remote()
        ray.wait([candidate], timeout=c.run.call_timeout_s)
        broadcast_done = time.perf_counter()
        if c.algo.validation_episodes:
            # keep the update only if the new policy does at least as well on the validation
            # episodes as the one it would replace; else undo it in the learner
            self.display.status(f"iter {it}/{c.algo.iterations}  validating", force=True)
            score = self._episodes(candidate, c.algo.validation_episodes,
                                   c.algo.validation_seed, True)[0]
            stats["validation_return"] = score
            stats["accepted"] = float(score >= self.accepted_validation)
            if score >= self.accepted_validation:
                self.accepted_validation = score
                self.weights_ref = candidate
            else:
                self._get(self.learner.revert.remote())
        else:
            self.weights_ref = candidate
        validated = time.perf_counter()

        # -- evaluation ---------------------------------------------------------------------
        ev = (float("nan"), float("nan"))
        if it % c.eval.every == 0 or it == c.algo.iterations:
            self.display.status(f"iter {it}/{c.algo.iterations}  evaluating", force=True)
            ev = self._evaluate(it)
        eval_done = time.perf_counter()
        self.eval_total += eval_done - validated

        return self._row(it, trajectories, outcomes, stats, ev, sched, {
            "began": began, "search_began": search_began, "rollout_done": rollout_done_at,
            "search_done": search_done, "train_began": train_began, "train_done": train_done,
            "broadcast_done": broadcast_done, "validated": validated, "eval_done": eval_done})

    def _train(self, data_refs: list, it: int, rollout_data=None) -> dict:
        import ray

        try:
            return self._get(self.learner.train.remote(data_refs, it, rollout_data),
                             where=f"training in iteration {it}")
        except ray.exceptions.RayActorError:
            # The learner died: it restarts (max_restarts); restore it from the last checkpoint
            # (the state this iteration started from) and train again on the same data.
            log.warning("learner died during iteration %d; restoring it from the last "
                        "checkpoint and training again", it)
            self._until_alive(self.learner)
            ckpt = latest_checkpoint(self.logdir / CHECKPOINTS)
            if ckpt is not None:
                files, _ = checkpoint_state(ckpt)
                self._get(self.learner.restore.remote(files))
            # (with no checkpoint yet, the restarted actor is the initial state already)
            return self._get(self.learner.train.remote(data_refs, it, rollout_data),
                             where=f"training in iteration {it}")

    def _until_alive(self, actor) -> None:
        """Wait for a restarting actor to answer again (at most run.call_timeout_s)."""
        import ray

        deadline = time.time() + self.config.run.call_timeout_s
        while True:
            try:
                self._get(actor.pid.remote())
                return
            except ray.exceptions.RayActorError:
                if time.time() > deadline:
                    raise PolishError("an actor did not come back after a restart within "
                                      "run.call_timeout_s") from None
                time.sleep(0.5)

    def _evaluate(self, it: int) -> tuple[float, float]:
        c = self.config
        if c.eval.episodes == 0:
            return float("nan"), float("nan")
        return self._episodes(self.weights_ref, c.eval.episodes, c.eval.seed,
                              c.eval.deterministic)

    def _episodes(self, weights_ref, episodes: int, seed: int, deterministic: bool
                  ) -> tuple[float, float]:
        """(mean, std) return of ``episodes`` episodes from reset(seed + e), spread over the
        rollout workers."""
        import ray

        chunks = [c for c in np.array_split(np.arange(episodes), len(self.rollout_workers))
                  if len(c)]

        def submit():
            return [w.evaluate.remote(weights_ref, len(chunk), seed + int(chunk[0]),
                                      deterministic)
                    for w, chunk in zip(self.rollout_workers, chunks)]

        try:
            parts = self._get(submit())
        except ray.exceptions.RayActorError:
            # A rollout worker died (it restarts): evaluate again, same seeds, same episodes.
            log.warning("a rollout worker died during an evaluation; evaluating again")
            parts = self._get(submit())
        returns = [r for part in parts for r in part]
        return float(np.mean(returns)), float(np.std(returns))

    def _row(self, it, trajectories, outcomes, stats, ev, sched, tm) -> dict:
        c = self.config
        summaries = [o.summary for o in outcomes]
        seg_seconds = np.array([s["seconds"] for s in summaries])
        search_ret = np.array([s["search_return"] for s in summaries])
        pol_ret = np.array([s["policy_return"] for s in summaries])
        pol_mean_ret = np.array([s["policy_mean_return"] for s in summaries])
        rollout_s = (tm["rollout_done"] or tm["search_done"]) - tm["began"]
        search_s = tm["search_done"] - tm["search_began"]
        train_s = tm["train_done"] - tm["train_began"]
        broadcast_s = tm["broadcast_done"] - tm["train_done"]
        validation_s = tm["validated"] - tm["broadcast_done"]
        eval_s = tm["eval_done"] - tm["validated"]
        iteration_s = tm["eval_done"] - tm["began"]
        releases = self._releases(trajectories, outcomes)
        ideal = release_schedule(releases, [s["seconds"] for s in summaries], len(self.workers))
        # Ray's share: what the rollout + search phase took beyond the best schedule of the
        # measured compute (dispatch, transfers, waiting on results and stragglers), plus the
        # hand-off of the data to the learner and the broadcast of the new weights.
        phase_s = tm["search_done"] - tm["began"]
        # (the training call's wall-clock beyond the learner's compute: the round trip, the
        # fetch of data not yet prefetched, and any wait for the prefetches still queued)
        handoff_s = max(0.0, train_s - stats.get("compute_s", train_s))
        ray_overhead = max(0.0, phase_s - ideal) + handoff_s + broadcast_s
        env_steps_search = int(sum(s["env_steps"] for s in summaries))
        env_steps_rollout = int(sum(tr["length"] for tr in trajectories.values()))
        prev = self.history[-1] if self.history else {}
        row = {
            "iteration": it,
            "eval/return_mean": ev[0], "eval/return_std": ev[1],
            "rollout/return_mean": float(np.mean([tr["return"] for tr in trajectories.values()])),
            "rollout/length_mean": float(np.mean([tr["length"] for tr in trajectories.values()])),
            "search/return_mean": float(search_ret.mean()),
            "search/policy_return_mean": float(pol_ret.mean()),
            "search/policy_mean_action_return_mean": float(pol_mean_ret.mean()),
            "search/improvement_mean": float((search_ret - pol_ret).mean()),
            "search/improvement_std": float((search_ret - pol_ret).std()),
            "search/improvement_over_mean_action": float((search_ret - pol_mean_ret).mean()),
            "search/kl_mean": float(np.mean([s["kl"] for s in summaries])),
            "search/segments": len(summaries),
            "search/retries": sched.stats.retries,
            "search/timeouts": sched.stats.timeouts,
            "search/worker_failures": sched.stats.worker_failures,
            "train/loss": stats.get("loss"), "train/policy_loss": stats.get("policy_loss"),
            "train/kl": stats.get("kl"), "train/entropy": stats.get("entropy"),
            "train/value_loss": stats.get("value_loss"), "train/grad_norm": stats.get("grad_norm"),
            "train/updates": stats.get("updates"), "train/dataset_size": stats["dataset_size"],
            "train/kl_old": stats.get("kl_old_final"),
            "train/mean_shift_std": stats.get("mean_shift_std"),
            "train/target_shift_std": stats.get("target_shift_std"),
            "train/policy_std": stats.get("policy_std"),
            "train/learning_rate": stats.get("learning_rate"),
            "train/accepted": stats.get("accepted"),
            "validation/return_mean": stats.get("validation_return"),
            "search/segment_advantage_mean": float(np.mean([s["segment_advantage"]
                                                             for s in summaries])),
            "search/segments_better": float(np.mean([s["segment_advantage"] > 0
                                                      for s in summaries])),
            "train/new_rows": stats["new_rows"],
            "time/rollout_s": rollout_s, "time/search_s": search_s, "time/train_s": train_s,
            "time/broadcast_s": broadcast_s, "time/eval_s": eval_s,
            "time/validation_s": validation_s,
            "time/iteration_s": iteration_s,
            "time/ideal_rollout_search_s": ideal,
            "time/ray_overhead_s": ray_overhead,
            "time/ray_overhead_share": ray_overhead / iteration_s if iteration_s > 0 else None,
            "time/segment_mean_s": float(seg_seconds.mean()),
            "time/segment_max_s": float(seg_seconds.max()),
            "time/segment_p50_s": float(np.median(seg_seconds)),
            "time/segment_total_s": float(seg_seconds.sum()),
            # training wall-clock so far (evaluations excluded); run_clock: everything
            "time/wall_clock_s": self.training_elapsed(),
            "time/run_clock_s": self.elapsed(),
            "env_steps/search": env_steps_search,
            "env_steps/rollout": env_steps_rollout,
            "env_steps/total": prev.get("env_steps/total", 0) + env_steps_search + env_steps_rollout,
            "env_steps/search_total": prev.get("env_steps/search_total", 0) + env_steps_search,
        }
        self.metrics.log(it, row, segment_seconds=seg_seconds,
                         extra={"segments/seconds": [round(float(x), 6) for x in seg_seconds],
                                "segments/release": [round(float(x), 6) for x in releases],
                                "segments/worker": [o.worker for o in outcomes]})
        return row

    def _releases(self, trajectories: dict, outcomes: list) -> list[float]:
        """When each segment could start at the earliest, from the iteration's start: once its
        start state exists (pipelined) or once the rollouts are done (not pipelined). With
        these, the best schedule of the measured compute is the phase with no overhead."""
        R = len(self.rollout_workers)
        offsets, ready_at = {}, {}
        for j in sorted(trajectories):  # a rollout worker rolls its trajectories one by one
            w = j % R
            offsets[j] = ready_at.get(w, 0.0)
            ready_at[w] = offsets[j] + trajectories[j].get("seconds", 0.0)
        rollouts_done = max(ready_at.values(), default=0.0)
        releases = []
        for o in outcomes:
            _, j, index = o.key
            if self.config.run.pipeline:
                times = trajectories.get(j, {}).get("start_times") or [0.0]
                releases.append(offsets.get(j, 0.0) + times[min(index, len(times) - 1)])
            else:
                releases.append(rollouts_done)
        return releases

    def _checkpoint(self, it: int) -> Path:
        began = time.perf_counter()
        files = dict(self._get(self.learner.state_files.remote()))
        state = {"iteration": it, "config": self.config.to_dict(),
                 "history": self.history, "elapsed_s": self.elapsed(),
                 "train_clock_s": self.training_elapsed(),
                 "accepted_validation": self.accepted_validation,
                 "env_id": self.config.env.id, "obs_dim": self.obs_dim, "act_dim": self.act_dim}
        files["state.json"] = json.dumps(state, default=_json_default).encode()
        path = write_checkpoint(self.logdir / CHECKPOINTS, it, files)
        prune_checkpoints(self.logdir / CHECKPOINTS, self.config.run.keep_checkpoints,
                          _best_iteration(self.history))
        self.metrics.writer.add_scalar("time/checkpoint_s", time.perf_counter() - began, it)
        return path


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


def _best_iteration(history: list[dict]) -> int | None:
    """The iteration (>= 1: one with a checkpoint) with the highest evaluation return."""
    scored = [(r["eval/return_mean"], r["iteration"]) for r in history
              if r.get("iteration", 0) >= 1 and r.get("eval/return_mean") is not None
              and math.isfinite(r["eval/return_mean"])]
    return max(scored)[1] if scored else None


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(type(o).__name__)


# What a resumed run may change: how long it runs and where/how wide, not what it computes.
RESUMABLE_KEYS = ("algo.iterations", "run.logdir", "run.address", "run.num_cpus", "run.workers",
                  "run.rollout_workers", "run.max_in_flight", "run.segment_timeout_s",
                  "run.call_timeout_s", "run.max_retries", "run.keep_checkpoints")


def _resume_config(saved: Config, given: Config) -> Config:
    """The run's saved config with the given values of ``RESUMABLE_KEYS``; any other key that
    differs is refused (it would not be the same run)."""
    s, g = saved.to_dict(), given.to_dict()
    for section in s:
        for key in s[section]:
            dotted = f"{section}.{key}"
            if dotted not in RESUMABLE_KEYS and s[section][key] != g[section][key]:
                raise PolishError(
                    f"--resume: config key {dotted} = {g[section][key]!r} differs from the run's "
                    f"{s[section][key]!r}; resume with the run's own config (omit --config) or "
                    "start a new run in another --logdir")
    return saved.replace(**{k: g[k.split(".")[0]][k.split(".")[1]] for k in RESUMABLE_KEYS})


def _progress_line(it: int, iterations: int, rollouts_done: int, rollouts: int, done: int,
                   known: int, elapsed: float) -> str:
    """The search phase, live: segments searched of those known so far (more appear while
    rollouts run), and an ETA from the rate so far once every segment is known."""
    if rollouts_done < rollouts:
        total = f"{known}+ (rollouts {rollouts_done}/{rollouts} running)"
        eta = ""
    else:
        total = str(known)
        eta = ""
        if 0 < done < known and elapsed > 0:
            eta = f"  ETA {(known - done) * elapsed / done:.0f}s"
    return f"iter {it}/{iterations}  searching: {done}/{total} segments  {elapsed:.0f}s{eta}"


def _summary_line(row: dict, total: int, horizon: int) -> str:
    ev = row.get("eval/return_mean")
    ev_txt = f"eval {ev:.1f} ± {row['eval/return_std']:.1f} (T={horizon})" if ev is not None \
        and not math.isnan(ev) else "eval -"
    return (f"iter {row['iteration']}/{total}  {ev_txt}  rollout {row['rollout/return_mean']:.1f}"
            f"  search-policy {row['search/improvement_mean']:+.2f}"
            f"  KL {row['search/kl_mean']:.3f}  segments {row['search/segments']}"
            f"  {row['time/iteration_s']:.1f}s (rollout {row['time/rollout_s']:.1f}"
            f" search {row['time/search_s']:.1f} train {row['time/train_s']:.1f}"
            f" broadcast {row['time/broadcast_s']:.2f} eval {row['time/eval_s']:.1f})")
