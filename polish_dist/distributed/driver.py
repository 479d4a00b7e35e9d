"""The driver: Algorithm 1's iteration loop over the Ray roles.

    per iteration:  pipeline.collect(weights)    rollouts stream start states; their segments
                                                 are searched on the MCTS workers as they appear
                                                 (the rollouts: the policy in use's, or the
                                                 last candidate's: algo.rollout_policy)
                    learner.train(segments)      in key order, never arrival order
                    learner.publish()            once, through the object store
                    validate (keep or undo)      validation.episodes
                    evaluate                     eval.episodes, the same episodes every time
                    checkpoint                   atomic; the newest few and the best are kept

Where the pieces live: ``run_dir`` (log-directory and resume rules, resolved before Ray
starts), ``pipeline`` (the event loop), ``group`` (restarts and retries, every role's),
``learner_client`` (the learner's calls and recovery), ``episodes`` (validation's and
evaluation's episodes on the rollout workers), ``telemetry`` (the metrics row and the
lines printed), ``actors`` (the roles).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from polish_dist import metric_keys as mk
from polish_dist.algorithm.envs import make_env
from polish_dist.algorithm.schedule import evaluates
from polish_dist.algorithm.validation import initial_bar, validate
from polish_dist.checkpoint import set_aside
from polish_dist.config import Config
from polish_dist.distributed import telemetry
from polish_dist.distributed.callbacks import Callback
from polish_dist.distributed.pipeline import PhaseStarted, Progress, RolloutsSubmitted
from polish_dist.metrics import Display, MetricsLog, initial_row
from polish_dist.run_dir import (CHECKPOINTS, RunLock, RunPlan, open_run_dir, plan_run,
                                 save_checkpoint)

__all__ = ["Callback", "Driver", "RunResult", "release_schedule"]
release_schedule = telemetry.release_schedule


class RunResult:
    def __init__(self, logdir, history, checkpoint, finished):
        self.logdir, self.history, self.checkpoint, self.finished = (logdir, list(history),
                                                                     checkpoint, finished)

    @property
    def final(self) -> dict:
        return self.history[-1] if self.history else {}


@dataclass(frozen=True)
class Learned:
    """What the learner's part of an iteration gave: its statistics, the weights in use after
    it (the candidate, or the old ones if validation undid it), the validation's verdict (None
    without validation), the learner's state files, and when training and publishing ended."""

    stats: object  # TrainStats
    weights: object  # ObjectRef of PolicyWeights
    verdict: object | None
    files: dict
    train_done: float
    broadcast_done: float


class Driver:
    def __init__(self, config: Config | RunPlan, resume: bool = False, overwrite: bool = False,
                 display: Display | None = None, workers: list | None = None,
                 rollout_workers: list | None = None, callbacks: list[Callback] = (),
                 ray_output: bool = False):
        """``config``: a ``Config`` (planned here) or a ``run_dir.RunPlan``. ``workers`` /
        ``rollout_workers``: actors to reuse (benchmarks running many short runs of one env);
        by default the driver starts its own. ``ray_output``: leave Ray's own messages among
        the run's lines (by default they go to ``<logdir>/ray.log``)."""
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
        self.show_ray_output = ray_output
        self.ray_output = None  # Ray's lines, diverted to <logdir>/ray.log while the run lasts
        # the roles: the MCTS and rollout workers (``group.ActorGroup``s) and the learner (its
        # ``LearnerClient``), once ``_start`` made them
        self.mcts = self.rollouts = self.learner = self.pipeline = None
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

        env = make_env(self.config.env)
        run_policy(self.config.policy, env, self.config.run.seed, self.plan.files)
        self.obs_dim, self.act_dim = env.obs_dim, env.act_dim

    # ------------------------------------------------------------------ the run
    def run(self) -> RunResult:
        c = self.config
        if self.start_iteration > c.algo.iterations:
            self.display.line(f"run in {self.logdir} already finished: {c.algo.iterations} "
                              f"iterations done (raise --iterations to continue it)")
            return RunResult(self.logdir, self.history, self.resume_from, finished=True)
        self.logdir.mkdir(parents=True, exist_ok=True)
        lock = RunLock(self.logdir).acquire()  # held until the run ends, however it ends
        try:
            return self._run_in_claimed_dir()
        finally:
            lock.release()

    def _run_in_claimed_dir(self) -> RunResult:
        c = self.config
        # only now: every check has passed
        self.software_changed = open_run_dir(self.plan, self.obs_dim, self.act_dim)
        self.metrics = MetricsLog(self.logdir, purge_step=self.start_iteration
                                  if self.resume_from is not None else None)
        self.began = time.perf_counter()
        try:
            self._banner()
            self._start()
            self._emit("on_start")
            where = "publishing the initial weights"
            self.weights_ref = self.learner.retrying(where, lambda: self.learner.publish(where))
            self._warm_up()
            self.ready_at = time.perf_counter()
            if self.resume_from is None:
                self._log_initial()
            checkpoint = self.resume_from
            for it in range(self.start_iteration, c.algo.iterations + 1):
                row, files = self.iteration(it)
                self.history.append(row)
                checkpoint = self._checkpoint(it, files)
                self._emit("on_iteration_end", it, row)
                self.display.line(telemetry.summary_line(row, c.algo.iterations,
                                                         c.env.max_episode_steps))
            return RunResult(self.logdir, self.history, checkpoint, finished=True)
        finally:
            self.metrics.close()
            if self.started_ray:
                import ray

                ray.shutdown()
            if self.ray_output is not None:
                self.ray_output.close()

    def _start(self) -> None:
        """Ray, the actors of every role, each up (however often one is lost meanwhile)."""
        import ray

        from polish_dist.distributed import actors
        from polish_dist.distributed.cluster import connect
        from polish_dist.distributed.episodes import Episodes
        from polish_dist.distributed.group import ActorGroup
        from polish_dist.distributed.learner_client import LearnerClient
        from polish_dist.distributed.pipeline import SegmentPipeline
        from polish_dist.distributed.ray_output import RAY_LOG, RayOutput

        c = self.config.run
        self.started_ray = connect(c.address, c.num_cpus)
        if not self.show_ray_output:
            self.ray_output = RayOutput(self.logdir / RAY_LOG).open()
        f = self.config.fault_tolerance
        self.mcts = ActorGroup(self.given_workers or actors.mcts_actors(self.config, c.workers),
                               f, "MCTS worker")
        self.rollouts = ActorGroup(self.given_rollout_workers or actors.rollout_actors(
            self.config, c.rollout_workers), f, "rollout worker")
        # the learner reads its starting state from the run directory (a resume's checkpoint)
        self.learner = LearnerClient(actors.learner_actor(self.config, self.logdir / CHECKPOINTS),
                                     f, self.logdir / CHECKPOINTS)
        self._phase("start-up", self.start_iteration)
        self.mcts.wait_up()
        self.rollouts.wait_up()
        self.learner.wait_up()
        self.pipeline = SegmentPipeline(self.config, self.mcts, self.rollouts, self.learner)
        self.episodes = Episodes(self.rollouts)
        self.display.line(telemetry.cluster_line(
            c, int(ray.cluster_resources().get("CPU", 0)), c.workers, c.rollout_workers))
        if self.ray_output is not None:
            self.display.line(f"  Ray's own messages: {self.ray_output.path} (--ray-output to "
                              "show them here)")

    def _warm_up(self) -> None:
        """Let each MCTS worker build its numpy policy once (a one-step search)."""
        self._phase("warm-up", self.start_iteration)
        env = make_env(self.config.env)
        env.reset(seed=0)
        self.mcts.call_all("warm_up", [(env.snapshot(), self.weights_ref, self.config.search)]
                           * len(self.mcts), where="the warm-up")

    def _emit(self, event: str, *args) -> None:
        for cb in self.callbacks:
            getattr(cb, event, lambda *a: None)(self, *args)

    def _phase(self, phase: str, iteration: int) -> None:
        self._emit("on_phase", phase, iteration)

    def _on_pipeline(self, event) -> None:
        c = self.config
        if isinstance(event, PhaseStarted):
            self._phase(event.phase, event.iteration)
        elif isinstance(event, RolloutsSubmitted):
            self._emit("on_rollouts_submitted", event.iteration)
        elif isinstance(event, Progress):
            self._emit("on_search_progress", event.iteration, event.done, event.known)
            self.display.status(telemetry.progress_line(
                event.iteration, c.algo.iterations, event.rollouts_done, event.rollouts,
                event.done, event.known, event.elapsed))

    # ------------------------------------------------------------------ clocks
    def elapsed(self) -> float:
        return self.elapsed_before + (time.perf_counter() - self.began)

    def training_elapsed(self) -> float:
        """Wall-clock since the actors were up, evaluations excluded: what the figures compare
        across methods (PPO's clock likewise leaves out its start-up and evaluations)."""
        return self.train_clock_before + (time.perf_counter() - self.ready_at) - self.eval_total

    def _log_initial(self) -> None:
        """Iteration 0: the initial policy's evaluation, the start of every curve."""
        c = self.config
        began = time.perf_counter()
        ev = self.episodes.evaluate(self.weights_ref, c.eval)
        self.eval_total += time.perf_counter() - began
        self.accepted_validation, steps = initial_bar(
            c.validation.mode, self.episodes, self.weights_ref, c.validation.episodes,
            c.validation.first_seed(c.run.seed))
        row = {**initial_row(ev, self.accepted_validation, steps),
               mk.TIME_EVAL_S: time.perf_counter() - began, mk.TIME_WALL_CLOCK_S: 0.0,
               mk.TIME_RUN_CLOCK_S: self.elapsed()}
        self.metrics.log(0, row)
        self.history.append(row)
        self.display.line(f"iter 0/{c.algo.iterations}  initial policy  eval "
                          f"{ev[0]:.1f} ± {ev[1]:.1f} (T={c.env.max_episode_steps}, "
                          f"{c.eval.episodes} episodes)")

    # ------------------------------------------------------------------ one iteration
    def iteration(self, it: int) -> tuple[dict, dict]:
        """One iteration of Algorithm 1: its metrics row and the learner's state files (what
        the checkpoint keeps)."""
        c = self.config
        began = time.perf_counter()
        collected = self.pipeline.collect(self.weights_ref, it, self._on_pipeline,
                                          rollout_ref=self._rollout_weights(it))

        # -- training (Line 15), publishing, keeping or undoing, the checkpoint's state --------
        self.display.status(f"iter {it}/{c.algo.iterations}  training on "
                            f"{len(collected.outcomes)} segments", force=True)
        train_began = time.perf_counter()
        self._emit("on_train_start", it)
        learned = self._learn(it, collected)
        self.weights_ref = learned.weights
        if learned.verdict is not None:
            self.accepted_validation = learned.verdict.bar
        validated = time.perf_counter()

        # -- evaluation ----------------------------------------------------------------------
        ev = (float("nan"), float("nan"))
        if evaluates(it, c.eval.every, c.algo.iterations):
            self.display.status(f"iter {it}/{c.algo.iterations}  evaluating", force=True)
            self._phase("evaluation", it)
            ev = self.episodes.evaluate(self.weights_ref, c.eval)
        eval_done = time.perf_counter()
        self.eval_total += eval_done - validated

        times = telemetry.IterationTimes(began, collected.search_done, train_began,
                                         learned.train_done, learned.broadcast_done, validated,
                                         eval_done)
        row, extra = telemetry.iteration_row(
            it, collected, learned.stats, ev, learned.verdict,
            self.history[-1] if self.history else {}, times,
            telemetry.Layout(len(self.mcts), len(self.rollouts), c.scheduling.pipeline),
            self.training_elapsed(), self.elapsed())
        self.metrics.log(it, row, segment_seconds=extra[mk.SEGMENTS_SECONDS], extra=extra)
        return row, learned.files

    def _rollout_weights(self, it: int):
        """The weights this iteration's rollouts use (the searches are always around the
        policy in use): the policy in use, or under ``algo.rollout_policy: candidate`` the
        learner's last trained ones (read from the learner, so a resumed or restarted run
        rolls out what the first would have)."""
        if self.config.algo.rollout_policy != "candidate":
            return self.weights_ref
        where = f"publishing the candidate for iteration {it}"
        return self.learner.retrying(where, lambda: self.learner.publish(where, candidate=True))

    def _learn(self, it: int, collected) -> Learned:
        """The learner's part of an iteration: train on the segments, publish the candidate
        weights, keep them or undo them (validation), and hand over the state to checkpoint.
        If the learner dies anywhere in it, or died since the last iteration (a restarted
        learner answers LearnerRestarted), it restarts, the last checkpoint (the state this
        iteration started from) is put back, and the whole part runs again on the same data:
        every step is a pure function of that state and data, so the result is the same."""
        data = [o.data for o in collected.outcomes]
        rollout_data = None
        if self.config.train.uses_rollouts:
            rollout_data = [collected.trajectories[j].data for j in sorted(collected.trajectories)]
        where = f"training in iteration {it}"
        return self.learner.retrying(
            where, lambda: self._learn_once(it, data, rollout_data, where))

    def _learn_once(self, it: int, data, rollout_data, where: str) -> Learned:
        c, learner = self.config, self.learner
        self._phase("train", it)
        stats = learner.call("train", data, it, rollout_data, where=where)
        train_done = time.perf_counter()
        self._phase("broadcast", it)
        candidate = learner.publish(where)
        broadcast_done = time.perf_counter()
        weights, verdict = candidate, None
        if c.validation.episodes and not stats.unchanged:  # (nothing to check: no verdict)
            self.display.status(f"iter {it}/{c.algo.iterations}  validating", force=True)
            self._phase("validation", it)
            verdict = validate(c.validation.mode, self.episodes, candidate,
                               self.weights_ref, c.validation.episodes,
                               c.validation.first_seed(c.run.seed), it,
                               self.accepted_validation,
                               c.validation.z, c.validation.confirm_episodes)
            if not verdict.kept:  # keep the weights in use; the learner goes back to them too
                weights = self.weights_ref
                learner.call("revert", where=where)
        return Learned(stats, weights, verdict, learner.call("state_files", where=where),
                       train_done, broadcast_done)

    def _checkpoint(self, it: int, files: dict) -> object:
        self._phase("checkpoint", it)
        began = time.perf_counter()
        state = {"iteration": it, "config": self.config.to_dict(),
                 "history": self.history, "elapsed_s": self.elapsed(),
                 "train_clock_s": self.training_elapsed(),
                 "accepted_validation": self.accepted_validation,
                 "env_id": self.config.env.id, "obs_dim": self.obs_dim, "act_dim": self.act_dim}
        path = save_checkpoint(self.logdir, it, files, state, self.config.run.keep_checkpoints,
                               telemetry.best_iteration(self.history))
        self.metrics.writer.add_scalar(mk.TIME_CHECKPOINT_S, time.perf_counter() - began, it)
        return path

    def _banner(self) -> None:
        """What this run is, before anything slow starts (and damaged checkpoints a resume
        passed over, set aside)."""
        for path, why in self.plan.skipped or []:
            kept = set_aside(path)
            self.display.line(f"resume: skipped the damaged checkpoint {path} ({why}); kept "
                              f"as {kept}")
        for line in telemetry.banner_lines(self.config, self.logdir, self.start_iteration,
                                           self.resume_from):
            self.display.line(line)
        if self.software_changed:  # (recorded in run.json's "resumes")
            self.display.line("resume: under other software than the run so far ("
                              + ", ".join(self.software_changed) + "): the iterations from "
                              "here may differ from the ones the first would have made")

