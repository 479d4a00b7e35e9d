"""The driver: Algorithm 1's iteration loop over the Ray roles.

    per iteration:  pipeline.collect(weights)    rollouts stream start states; their segments
                                                 are searched on the MCTS workers as they appear
                    learner.train(segments)      in key order, never arrival order
                    learner.get_weights()        published once, through the object store
                    validate (keep or undo)      algo.validation_episodes
                    evaluate                     eval.episodes, the same episodes every time
                    checkpoint                   atomic; the newest few and the best are kept

Where the pieces live: ``run_dir`` (log-directory and resume rules, resolved before Ray
starts), ``pipeline`` (the event loop), ``group`` (restarts and retries), ``telemetry`` (the
metrics row), ``actors`` (the roles).
"""

from __future__ import annotations

import json
import logging
import shutil
import time

import numpy as np

from polish_dist.algorithm.envs import make_env
from polish_dist.checkpoint import (latest_checkpoint, prune_checkpoints, set_aside,
                                    write_checkpoint)
from polish_dist.config import Config, dump_config
from polish_dist.errors import PolishError
from polish_dist.distributed import telemetry
from polish_dist.distributed.callbacks import Callback
from polish_dist.distributed.messages import LearnerRestarted
from polish_dist.distributed.pipeline import Progress, RolloutsSubmitted
from polish_dist.algorithm.validation import initial_bar, validate
from polish_dist.metrics import Display, MetricsLog, initial_row
from polish_dist.run_dir import CHECKPOINTS, RUN_FILE, RunPlan, checkpoint_state, holds_run, plan_run

__all__ = ["Callback", "Driver", "RunResult", "release_schedule"]
log = logging.getLogger("polish_dist")


class _LearnerLost(Exception):
    """The learner answered as a restarted incarnation: its state is not the run's."""
release_schedule = telemetry.release_schedule


class RunResult:
    def __init__(self, logdir, history, checkpoint, finished):
        self.logdir, self.history, self.checkpoint, self.finished = (logdir, list(history),
                                                                     checkpoint, finished)

    @property
    def final(self) -> dict:
        return self.history[-1] if self.history else {}


class Driver:
    def __init__(self, config: Config | RunPlan, resume: bool = False, overwrite: bool = False,
                 display: Display | None = None, workers: list | None = None,
                 rollout_workers: list | None = None, callbacks: list[Callback] = ()):
        """``config``: a ``Config`` (planned here) or a ``run_dir.RunPlan``. ``workers`` /
        ``rollout_workers``: actors to reuse (benchmarks running many short runs of one env);
        by default the driver starts its own."""
        self.plan = config if isinstance(config, RunPlan) else plan_run(
            config, resume=resume, overwrite=overwrite)
        self.config = self.plan.config
        self.logdir = self.plan.logdir
        self.display = display or Display()
        self.callbacks = list(callbacks)
        self.given_workers, self.given_rollout_workers = workers, rollout_workers
        state = self.plan.state or {}
        self.history: list[dict] = list(state.get("history", []))
        self.elapsed_before = float(state.get("elapsed_s", 0.0))  # before a resume
        self.train_clock_before = float(state.get("train_clock_s", 0.0))
        self.accepted_validation: float | None = state.get("accepted_validation")
        self.started_ray = False
        self.workers = self.rollout_workers = self.learner = self.scheduler = None
        self.metrics: MetricsLog | None = None
        self.began = self.ready_at = time.perf_counter()
        self.eval_total = 0.0  # evaluation time, left out of the training clock
        self._check_env_and_policy()

    @property
    def resume_from(self):
        return self.plan.resume_from

    @property
    def start_iteration(self) -> int:
        return self.plan.start_iteration

    def _check_env_and_policy(self) -> None:
        """Fail before Ray starts: the env id, the initial policy and its shapes."""
        from polish_dist.algorithm.learning.learner import run_policy

        env = make_env(self.config.env, self.config.run.emulate_step_s)
        run_policy(self.config.policy, env, self.config.run.seed, self.plan.files)
        self.obs_dim, self.act_dim = env.obs_dim, env.act_dim

    # ------------------------------------------------------------------ the run
    def run(self) -> RunResult:
        c = self.config
        if self.start_iteration > c.algo.iterations:
            self.display.line(f"run in {self.logdir} already finished: {c.algo.iterations} "
                              f"iterations done (raise --iterations to continue it)")
            return RunResult(self.logdir, self.history, self.resume_from, finished=True)
        if self.plan.overwrite and holds_run(self.logdir):
            shutil.rmtree(self.logdir)  # only now: every check has passed
        self.logdir.mkdir(parents=True, exist_ok=True)
        (self.logdir / "config.yaml").write_text(dump_config(c))
        if self.resume_from is None:
            (self.logdir / RUN_FILE).write_text(json.dumps(
                {"env": c.env.id, "created": time.time(), "obs_dim": self.obs_dim,
                 "act_dim": self.act_dim}, indent=1))
        self.metrics = MetricsLog(self.logdir, purge_step=self.start_iteration
                                  if self.resume_from is not None else None)
        self.began = time.perf_counter()
        try:
            self._banner()
            self._start()
            self._emit("on_start")
            self.ready_at = time.perf_counter()
            self.weights_ref = self.learner.get_weights.remote()
            if self.resume_from is None:
                self._log_initial()
            checkpoint = self.resume_from
            for it in range(self.start_iteration, c.algo.iterations + 1):
                row = self.iteration(it)
                self.history.append(row)
                checkpoint = self._checkpoint(it)
                self._emit("on_iteration_end", it, row)
                self.display.line(telemetry.summary_line(row, c.algo.iterations,
                                                         c.env.max_episode_steps))
            return RunResult(self.logdir, self.history, checkpoint, finished=True)
        finally:
            self.metrics.close()
            if self.started_ray:
                import ray

                ray.shutdown()

    def _start(self) -> None:
        from polish_dist.distributed import actors
        from polish_dist.distributed.cluster import connect
        from polish_dist.distributed.group import ActorGroup
        from polish_dist.distributed.pipeline import SegmentPipeline

        c = self.config.run
        self.started_ray = connect(c.address, c.num_cpus)
        self.workers = self.given_workers or actors.mcts_actors(self.config, c.workers)
        self.rollout_workers = self.given_rollout_workers or actors.rollout_actors(
            self.config, c.rollout_workers)
        self.learner = actors.learner_actor(self.config, self.plan.files)
        groups = dict(call_timeout_s=c.call_timeout_s, max_retries=c.max_retries)
        self.mcts = ActorGroup(self.workers, role="MCTS worker", **groups)
        self.rollouts = ActorGroup(self.rollout_workers, role="rollout worker", **groups)
        self.learners = ActorGroup([self.learner], role="learner", **groups)
        self.pipeline = SegmentPipeline(self.config, self.mcts, self.rollouts, self.learner)
        actors.wait_until_up(self.workers + self.rollout_workers + [self.learner],
                             c.call_timeout_s)
        self.learner_incarnation = self.learners.get(self.learner.incarnation.remote())
        self._banner_cluster()
        self._warm_up()

    def _warm_up(self) -> None:
        """Let each MCTS worker build its numpy policy once (a one-step search)."""
        env = make_env(self.config.env, self.config.run.emulate_step_s)
        env.reset(seed=0)
        start, weights = env.snapshot(), self.learner.get_weights.remote()
        self.mcts.get([w.run_segments.options(num_returns=2).remote(
            [start], weights, 1, self.config.search, [0], [(0, 0, 0)])[0] for w in self.workers])

    def _emit(self, event: str, *args) -> None:
        for cb in self.callbacks:
            getattr(cb, event, lambda *a: None)(self, *args)

    def _on_pipeline(self, event) -> None:
        c = self.config
        if isinstance(event, RolloutsSubmitted):
            self._emit("on_rollouts_submitted", event.iteration)
        elif isinstance(event, Progress):
            self.scheduler = self.pipeline.scheduler
            self._emit("on_search_progress", event.iteration, event.done, event.known)
            self.display.status(telemetry.progress_line(
                event.iteration, c.algo.iterations, event.rollouts_done, event.rollouts,
                event.done, event.known, event.elapsed))

    # ------------------------------------------------------------------ clocks and episodes
    def elapsed(self) -> float:
        return self.elapsed_before + (time.perf_counter() - self.began)

    def training_elapsed(self) -> float:
        """Wall-clock since the actors were up, evaluations excluded: what the figures compare
        across methods (PPO's clock likewise leaves out its start-up and evaluations)."""
        return self.train_clock_before + (time.perf_counter() - self.ready_at) - self.eval_total

    def _run_episodes(self, weights_ref, episodes: int, seed: int, deterministic: bool = True
                      ) -> list[tuple[float, int]]:
        """(return, length) of ``episodes`` episodes from reset(seed + e), spread over the
        rollout workers."""
        chunks = [ch for ch in np.array_split(np.arange(episodes), len(self.rollouts)) if len(ch)]
        parts = self.rollouts.call_all(
            "episodes", [(weights_ref, len(ch), seed + int(ch[0]), deterministic)
                         for ch in chunks], where="an evaluation")
        return [r for part in parts for r in part]

    def _evaluation(self) -> tuple[float, float]:
        e = self.config.eval
        if e.episodes == 0:
            return float("nan"), float("nan")
        returns = [r for r, _ in self._run_episodes(self.weights_ref, e.episodes, e.seed)]
        return float(np.mean(returns)), float(np.std(returns))

    def _log_initial(self) -> None:
        """Iteration 0: the initial policy's evaluation, the start of every curve."""
        c = self.config
        began = time.perf_counter()
        ev = self._evaluation()
        self.eval_total += time.perf_counter() - began
        self.accepted_validation, steps = initial_bar(
            c.algo.validation, self._run_episodes, self.weights_ref, c.algo.validation_episodes,
            c.algo.validation_seed)
        row = {**initial_row(ev, self.accepted_validation, steps),
               "time/eval_s": time.perf_counter() - began, "time/wall_clock_s": 0.0,
               "time/run_clock_s": self.elapsed()}
        self.metrics.log(0, row)
        self.history.append(row)
        self.display.line(f"iter 0/{c.algo.iterations}  initial policy  eval "
                          f"{ev[0]:.1f} ± {ev[1]:.1f} (T={c.env.max_episode_steps}, "
                          f"{c.eval.episodes} episodes)")

    # ------------------------------------------------------------------ one iteration
    def iteration(self, it: int) -> dict:

        c = self.config
        tm = telemetry.IterationTimes(began=time.perf_counter())
        collected = self.pipeline.collect(self.weights_ref, it, self._on_pipeline)
        tm.search_done = collected.search_done

        # -- training (Line 15), publishing, keeping or undoing, the checkpoint's state --------
        self.display.status(f"iter {it}/{c.algo.iterations}  training on "
                            f"{len(collected.outcomes)} segments", force=True)
        tm.train_began = time.perf_counter()
        self._emit("on_train_start", it)
        stats, self.weights_ref, verdict, self._state_files = self._learn(it, collected, tm)
        if verdict is not None:
            self.accepted_validation = verdict.bar
        tm.validated = time.perf_counter()

        # -- evaluation ----------------------------------------------------------------------
        ev = (float("nan"), float("nan"))
        if it % c.eval.every == 0 or it == c.algo.iterations:
            self.display.status(f"iter {it}/{c.algo.iterations}  evaluating", force=True)
            ev = self._evaluation()
        tm.eval_done = time.perf_counter()
        self.eval_total += tm.eval_done - tm.validated

        row, extra = telemetry.iteration_row(
            it, collected, stats, ev, verdict, self.history[-1] if self.history else {}, tm,
            telemetry.Layout(len(self.workers), len(self.rollout_workers), c.run.pipeline),
            self.training_elapsed(), self.elapsed())
        self.metrics.log(it, row, segment_seconds=extra["segments/seconds"], extra=extra)
        return row

    def _learn(self, it: int, collected, tm: telemetry.IterationTimes):
        """The learner's part of an iteration: train on the segments, publish the candidate
        weights, keep them or undo them (validation), and hand over the state to checkpoint.
        If the learner dies anywhere in it, or died since the last iteration (a restarted
        learner answers LearnerRestarted), it restarts, the last checkpoint (the state this
        iteration started from) is put back, and the whole part runs again on the same data:
        every step is a pure function of that state and data, so the result is the same.
        Returns (stats, weights in use, the validation's Verdict or None, files)."""
        import ray

        c = self.config
        data = [o.data for o in collected.outcomes]
        rollout_data = None
        if c.train.uses_rollouts:
            rollout_data = [collected.trajectories[j].data for j in sorted(collected.trajectories)]
        where = f"training in iteration {it}"
        for attempt in range(c.run.max_retries + 1):
            try:
                if attempt:
                    self._restore_learner()
                return self._learn_once(it, data, rollout_data, tm, where)
            except (ray.exceptions.RayActorError, _LearnerLost):
                if attempt == c.run.max_retries:
                    raise PolishError(f"{where}: the learner died {attempt + 1} times; giving "
                                      f"up (run.max_retries = {c.run.max_retries})") from None
                log.warning("the learner died during iteration %d; restoring it from the last "
                            "checkpoint and training again", it)

    def _learn_once(self, it: int, data, rollout_data, tm: telemetry.IterationTimes,
                    where: str):
        c = self.config
        token = self.learner_incarnation

        def answer(ref):
            value = self.learners.get(ref, where)
            if isinstance(value, LearnerRestarted):  # restarted since the last call
                raise _LearnerLost
            return value

        stats = answer(self.learner.train.remote(data, it, rollout_data, token))
        tm.train_done = time.perf_counter()
        candidate = self.learner.get_weights.remote(token)
        answer(candidate)
        tm.broadcast_done = time.perf_counter()
        weights, verdict = candidate, None
        if c.algo.validation_episodes:
            self.display.status(f"iter {it}/{c.algo.iterations}  validating", force=True)
            verdict = validate(c.algo.validation, self._run_episodes, candidate,
                               self.weights_ref, c.algo.validation_episodes,
                               c.algo.validation_seed, it, self.accepted_validation,
                               c.algo.validation_z)
            if not verdict.kept:  # keep the weights in use; the learner goes back to them too
                weights = self.weights_ref
                answer(self.learner.revert.remote(token))
        files = answer(self.learner.state_files.remote(token))
        return stats, weights, verdict, files

    def _restore_learner(self) -> None:
        """A restarted learner gets the last checkpoint's state (the state this iteration
        started from); without a checkpoint, the state it was constructed with is that."""
        self.learners.until_alive(0)
        ckpt = latest_checkpoint(self.logdir / CHECKPOINTS)
        if ckpt is not None:
            self.learner_incarnation = self.learners.get(
                self.learner.restore.remote(checkpoint_state(ckpt)[0]), "restoring the learner")
        else:
            self.learner_incarnation = self.learners.get(self.learner.incarnation.remote())

    def _checkpoint(self, it: int) -> object:
        began = time.perf_counter()
        files = dict(self._state_files)
        state = {"iteration": it, "config": self.config.to_dict(),
                 "history": self.history, "elapsed_s": self.elapsed(),
                 "train_clock_s": self.training_elapsed(),
                 "accepted_validation": self.accepted_validation,
                 "env_id": self.config.env.id, "obs_dim": self.obs_dim, "act_dim": self.act_dim}
        files["state.json"] = json.dumps(state, default=_json_default).encode()
        path = write_checkpoint(self.logdir / CHECKPOINTS, it, files)
        prune_checkpoints(self.logdir / CHECKPOINTS, self.config.run.keep_checkpoints,
                          telemetry.best_iteration(self.history))
        self.metrics.writer.add_scalar("time/checkpoint_s", time.perf_counter() - began, it)
        return path

    # ------------------------------------------------------------------ what it says
    def _banner(self) -> None:
        """What this run is, before anything slow starts."""
        c = self.config
        init = c.policy.init or "a fresh network (no --init)"
        state = (f"resuming from iteration {self.start_iteration} (checkpoint "
                 f"{self.resume_from})" if self.resume_from is not None else "a new run")
        for path, why in self.plan.skipped or []:
            kept = set_aside(path)
            self.display.line(f"resume: skipped the damaged checkpoint {path} ({why}); kept "
                              f"as {kept}")
        self.display.line(
            f"POLISH on {c.env.id}: T = {c.env.max_episode_steps} steps, t = "
            f"{c.algo.segment_length}, {c.algo.rollouts} rollout(s) per iteration, "
            f"{c.algo.iterations} iterations; {state}")
        trust = f", trust region {c.train.kl_coef:g}" if c.train.kl_coef else ""
        kept = ""
        if c.algo.validation_episodes and c.algo.validation == "paired":
            kept = (f"; updates kept if better than the policy in use by >= "
                    f"{c.algo.validation_z:g} standard errors on {c.algo.validation_episodes} "
                    "fresh validation episodes")
        elif c.algo.validation_episodes:
            kept = (f"; updates kept if {c.algo.validation_episodes} fixed validation "
                    "episodes do no worse than the best kept")
        self.display.line(
            f"  search: K = {c.search.num_actions} actions, {c.search.simulations} simulations "
            f"per step; target: {c.train.target} weights ({c.train.target_form}){trust}{kept}")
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


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(type(o).__name__)
