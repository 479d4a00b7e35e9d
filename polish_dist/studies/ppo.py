"""PPO with stable-baselines3: pretraining the initial policy, and PPO as a baseline.

``pretrain`` produces what ``polish-dist run --init`` takes: an SB3 PPO ``.zip`` and, beside
it, its VecNormalize statistics (``<name>_vecnormalize.pkl``). ``continue_ppo`` trains PPO on
from the same initial policy under a wall-clock and/or env-step budget, logging evaluations in
the same ``metrics.jsonl`` format as a POLISH run, so the figure commands read both alike;
optionally with other hyperparameters (``ppo_kwargs``: a smaller step for a converged policy)
and under POLISH's held-out check (``gate``: ``ValidationGate``).
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from stable_baselines3.common.callbacks import BaseCallback

from polish_dist import metric_keys as mk
from polish_dist.errors import PolishError
from polish_dist.metrics import Display, MetricsLog
from polish_dist.provenance import software
from polish_dist.runtime import one_torch_thread
from polish_dist.algorithm.policy import METADATA_KEY, Policy, vecnormalize_path


def _make_vec_env(env_id: str, n_envs: int, seed: int, env_kwargs=None, max_episode_steps=None):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from polish_dist.algorithm.envs.snapshot_env import make_gym_env

    make_gym_env(env_id, env_kwargs).close()  # a clear error for an unknown id, before forking
    kwargs = dict(env_kwargs or {})
    if max_episode_steps:
        kwargs["max_episode_steps"] = max_episode_steps
    cls = SubprocVecEnv if n_envs > 1 else DummyVecEnv
    return make_vec_env(env_id, n_envs=n_envs, seed=seed, vec_env_cls=cls, env_kwargs=kwargs)


# What PPO's hyperparameters may be changed to when it continues from a saved model (the rest
# define the model: the network, the rollout length, the discount).
PPO_KWARGS = {"learning_rate": float, "target_kl": float, "clip_range": float,
              "n_epochs": int, "batch_size": int, "ent_coef": float}


def parse_ppo_kwargs(items) -> dict:
    """``["learning_rate=1e-4", ...]`` -> typed keyword arguments (``PPO_KWARGS``); a bad name
    or value raises a one-line ``PolishError`` naming it."""
    out = {}
    for item in items or ():
        key, sep, value = str(item).partition("=")
        if not sep or key not in PPO_KWARGS:
            raise PolishError(f"PPO setting {item!r}: expected NAME=VALUE with NAME one of "
                              f"{', '.join(PPO_KWARGS)}")
        try:
            out[key] = PPO_KWARGS[key](value)
        except ValueError:
            raise PolishError(f"PPO setting {key} = {value!r}: expected a "
                              f"{PPO_KWARGS[key].__name__}") from None
        if out[key] <= 0 and key != "ent_coef":
            raise PolishError(f"PPO setting {key} = {value!r}: must be > 0")
    return out


@dataclass(frozen=True)
class GateSpec:
    """POLISH's held-out check applied to PPO (``algorithm/validation.py``, paired): every
    ``every`` updates, the policy now and the one last kept run the same ``episodes`` fresh
    episodes (reset seeds ``seed + gate * (episodes + confirm) + e``), and the updates are
    kept only if the mean difference is at least ``z`` standard errors (and, with ``confirm``,
    again with ``confirm`` more episodes pooled in)."""
    episodes: int = 20
    seed: int | None = None  # None: the PPO seed's own block (``config.validation_first_seed``)
    z: float = 1.0
    every: int = 1
    confirm: int = 0  # validation.confirm_episodes: more episodes an update that passes must pass

    def __post_init__(self):
        # (the command's flags name these; the API refuses the same values)
        for flag, value, ok, want in (
                ("--gate-episodes", self.episodes, self.episodes >= 1, ">= 1"),
                ("--gate-every", self.every, self.every >= 1, ">= 1"),
                ("--gate-confirm", self.confirm, self.confirm >= 0, ">= 0"),
                ("--gate-seed", self.seed, self.seed is None or self.seed >= 0,
                 ">= 0 (a reset seed)")):
            if not ok:
                raise PolishError(f"ppo: {flag} {value}: must be {want}")


class ValidationGate:
    """Keeps or undoes PPO's updates by ``GateSpec``; undoing puts back the policy kept, its
    optimizer state and the observation statistics it was validated with (VecNormalize's
    running mean and variance), so PPO goes on from exactly what was kept. Its episodes are
    real env steps (``steps``), counted in PPO's budget."""

    def __init__(self, spec: GateSpec, model, venv, env, env_id: str):
        self.spec, self.venv, self.env, self.env_id = spec, venv, env, env_id
        self.steps = 0
        self.checks = self.kept = 0
        self._kept = self._state(model)

    def _norm(self):
        from stable_baselines3.common.vec_env import VecNormalize

        from polish_dist.algorithm.policy import ObsNormalizer

        if not isinstance(self.venv, VecNormalize):
            return None
        return ObsNormalizer(self.venv.obs_rms.mean.copy(), self.venv.obs_rms.var.copy(),
                             self.venv.clip_obs, self.venv.epsilon)

    def _state(self, model) -> dict:
        rms = getattr(self.venv, "obs_rms", None)
        return {"policy": copy.deepcopy(model.policy.state_dict()),
                "optimizer": copy.deepcopy(model.policy.optimizer.state_dict()),
                "obs_rms": copy.deepcopy(rms), "numpy": self._numpy(model)}

    def _numpy(self, model):
        return Policy(model.policy, self.env_id, self._norm()).numpy()

    def check(self, model):
        """After an update (every ``spec.every``): the verdict (``validation.Verdict``)."""
        from polish_dist.algorithm.rollout import episodes
        from polish_dist.algorithm.validation import validate

        def run(policy, count, first):
            return episodes(self.env, policy, count, first, True)

        self.checks += 1
        candidate = self._numpy(model)
        verdict = validate("paired", run, candidate, self._kept["numpy"], self.spec.episodes,
                           self.spec.seed, self.checks, None, self.spec.z, self.spec.confirm)
        self.steps += verdict.env_steps
        if verdict.kept:
            self.kept += 1
            self._kept = self._state(model)
        else:
            self.restore(model)
        return verdict

    def restore(self, model) -> None:
        """Back to the policy last kept, as it was validated (its observation statistics too:
        a rollout after the last check moves them)."""
        model.policy.load_state_dict(self._kept["policy"])
        model.policy.optimizer.load_state_dict(self._kept["optimizer"])
        if self._kept["obs_rms"] is not None:
            self.venv.obs_rms = copy.deepcopy(self._kept["obs_rms"])


class ProgressCallback(BaseCallback):
    """Live status, an evaluation every ``eval_every`` updates (or, with ``eval_every_s``, after
    the first update past each multiple of that much training time), and a wall-clock budget
    (training time: evaluations are excluded, as they are from POLISH's comparisons)."""

    def __init__(self, total: int, display: Display, evaluate=None, eval_every: int = 0,
                 seconds: float | None = None, metrics: MetricsLog | None = None,
                 stop_at_total: bool = False, eval_every_s: float | None = None,
                 gate: ValidationGate | None = None):
        super().__init__()
        self.gate = gate
        self.verdict = None  # the gate's last
        self.eval_every_s = eval_every_s
        self.eval_slot = 0  # the last multiple of eval_every_s that had its evaluation
        self.stop_at_total = stop_at_total
        self.total = total
        self.display = display
        self.evaluate_fn = evaluate
        self.eval_every = eval_every
        self.seconds = seconds
        self.metrics = metrics
        self.updates = 0
        self.logged_at = (-1, -1)  # (updates, real steps) of the last row written
        self.eval_s = 0.0
        self.began = time.perf_counter()
        self.last_return = float("nan")
        # where PPO's time goes, for the cluster model (docs/results.md): collecting its rollouts
        # (parallel over envs on a cluster) and its gradient update (the learner's alone)
        self.rollout_s = self.update_s = 0.0
        self.rollout_began = self.update_began = self.began

    def train_seconds(self) -> float:
        return time.perf_counter() - self.began - self.eval_s

    def real_steps(self) -> int:
        """PPO's own env steps and its gate's validation episodes."""
        return int(self.num_timesteps) + (self.gate.steps if self.gate else 0)

    def _on_step(self) -> bool:
        # Stop exactly at the env-step budget too, not at the end of the next 2048-step rollout.
        if self.stop_at_total and self.real_steps() >= self.total:
            return False
        return self.seconds is None or self.train_seconds() < self.seconds

    def _on_rollout_end(self) -> None:
        self.rollout_s += time.perf_counter() - self.rollout_began
        self.update_began = time.perf_counter()
        if self.model.ep_info_buffer:
            self.last_return = float(np.mean([e["r"] for e in self.model.ep_info_buffer]))

    def _on_rollout_start(self) -> None:  # runs after every update (and once before the first)
        now = time.perf_counter()
        self.rollout_began = now
        if self.num_timesteps == 0:
            return
        self.update_s += now - self.update_began
        self.updates += 1
        undone = False
        if self.gate is not None and self.updates % self.gate.spec.every == 0:
            self.verdict = self.gate.check(self.model)  # (its time is training time)
            undone = not self.verdict.kept
        steps = f"{self.real_steps():,}" + (f"/{self.total:,}" if self.total < 10**12 else "")
        self.display.status(f"PPO update {self.updates}  {steps} steps  episode return "
                            f"{self.last_return:.1f}  {self.train_seconds():.0f}s")
        # (an undone update leaves the policy last evaluated: its evaluation would repeat it)
        if self.evaluate_fn and self._eval_due() and not undone:
            self.log_eval()
        self.rollout_began = time.perf_counter()  # (the evaluation is in neither part)

    def _eval_due(self) -> bool:
        if self.eval_every_s:
            # by training time: a wall-clock budget's update count isn't known in advance, and an
            # evaluation (30 whole episodes) costs as many steps as 10-15 updates
            slot = int(self.train_seconds() // self.eval_every_s)
            if slot <= self.eval_slot:
                return False
            self.eval_slot = slot
            return True
        return bool(self.eval_every) and self.updates % self.eval_every == 0

    def log_eval(self) -> None:
        # (the last row again only if steps were spent since: the rollout cut short at the
        # budget, which trained nothing but was paid for)
        if self.logged_at == (self.updates, self.real_steps()):
            return
        t0 = time.perf_counter()
        mean, std = self.evaluate_fn(self.model)
        self.eval_s += time.perf_counter() - t0
        row = {mk.EVAL_RETURN_MEAN: mean, mk.EVAL_RETURN_STD: std,
               mk.ROLLOUT_RETURN_MEAN: self.last_return, mk.TIME_WALL_CLOCK_S: self.train_seconds(),
               mk.TIME_PPO_ROLLOUT_S: self.rollout_s, mk.TIME_PPO_UPDATE_S: self.update_s,
               mk.ENV_STEPS_REAL_TOTAL: self.real_steps(), mk.ENV_STEPS_TOTAL: self.real_steps()}
        if self.gate is not None:
            row.update({mk.ENV_STEPS_VALIDATION: self.gate.steps,
                        mk.TRAIN_VALIDATION_CHECKS: self.gate.checks,
                        mk.TRAIN_VALIDATION_KEPT: self.gate.kept})
        self.metrics.log(self.updates, row)
        self.logged_at = (self.updates, self.real_steps())
        kept = (f"  {self.gate.kept} of {self.gate.checks} checks kept" if self.gate else "")
        self.display.line(f"PPO update {self.updates}  eval {mean:.1f} ± {std:.1f}  "
                          f"{self.real_steps():,} real steps{kept}  {self.train_seconds():.0f}s")


# rl-baselines3-zoo's tuned PPO for Ant (hyperparams/ppo.yml, the "Ant-v4" entry under "Tuned",
# tuned for 1e7 steps). The zoo ships it commented out: its active Ant entry is SB3's defaults
# with VecNormalize, the recipe of the first Ant policy. No policy_kwargs there: the network is
# SB3's default MlpPolicy, so the policy loads like the others.
ZOO_TUNED = {
    "Ant-v5": {"n_steps": 512, "batch_size": 32, "gamma": 0.98, "learning_rate": 1.90609e-05,
               "ent_coef": 4.9646e-07, "clip_range": 0.1, "n_epochs": 10, "gae_lambda": 0.8,
               "max_grad_norm": 0.6, "vf_coef": 0.677239},
}
HYPERPARAMS = ("sb3", "zoo-tuned")


def pretrain_kwargs(env_id: str, hyperparams: str = "sb3", n_steps: int | None = None) -> dict:
    """PPO's keyword arguments for a named set: ``sb3`` (SB3's defaults, the paper's recipe) or
    ``zoo-tuned`` (``ZOO_TUNED``); ``n_steps`` given overrides the set's."""
    if hyperparams not in HYPERPARAMS:
        raise PolishError(f"--hyperparams = {hyperparams!r}: expected one of "
                          f"{', '.join(HYPERPARAMS)}")
    kwargs = {"n_steps": 2048}
    if hyperparams == "zoo-tuned":
        if env_id not in ZOO_TUNED:
            raise PolishError(f"--hyperparams zoo-tuned: no tuned set for {env_id!r} (have "
                              f"{', '.join(ZOO_TUNED)})")
        kwargs = dict(ZOO_TUNED[env_id])
    if n_steps is not None:
        kwargs["n_steps"] = n_steps
    if kwargs["n_steps"] < 1:
        raise PolishError(f"--n-steps = {kwargs['n_steps']}: must be >= 1")
    return kwargs


class PretrainCheckpoint(BaseCallback):
    """Every ``every_s`` seconds, the model, its VecNormalize statistics and the steps done go to
    ``folder`` (written beside, then renamed: a kill mid-save leaves the last whole one), so an
    interrupted pretraining resumes there instead of starting over."""

    def __init__(self, folder: Path, settings: dict, venv, every_s: float,
                 seconds_before: float = 0.0, resumed_at: list[int] | None = None):
        super().__init__()
        self.folder, self.settings, self.venv, self.every_s = folder, settings, venv, every_s
        self.seconds_before, self.resumed_at = seconds_before, list(resumed_at or [])
        self.began = self.saved_at = time.perf_counter()

    def seconds(self) -> float:
        return self.seconds_before + time.perf_counter() - self.began

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:  # after each update: the model is whole here
        if self.num_timesteps and time.perf_counter() - self.saved_at >= self.every_s:
            self.save()

    def save(self) -> None:
        tmp = self.folder.with_name(self.folder.name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        self.model.save(tmp / "ppo.zip")
        if self.settings["normalize"]:
            self.venv.save(str(tmp / "ppo_vecnormalize.pkl"))
        (tmp / "progress.json").write_text(json.dumps(
            {"settings": self.settings, "timesteps": int(self.num_timesteps),
             "seconds": self.seconds(), "resumed_at": self.resumed_at}, indent=1))
        old = self.folder.with_name(self.folder.name + ".old")
        shutil.rmtree(old, ignore_errors=True)
        if self.folder.exists():
            self.folder.rename(old)
        tmp.rename(self.folder)
        shutil.rmtree(old, ignore_errors=True)
        self.saved_at = time.perf_counter()


def _read_resume(folder: Path, settings: dict) -> dict | None:
    """The progress of an interrupted pretraining in ``folder`` (None if there is none); one made
    with other settings is refused, not continued."""
    old = folder.with_name(folder.name + ".old")
    if not folder.is_dir() and old.is_dir():  # killed between the two renames
        old.rename(folder)
    progress = folder / "progress.json"
    if not progress.is_file():
        return None
    saved = json.loads(progress.read_text())
    if saved["settings"] != settings:
        diff = sorted(k for k in settings if saved["settings"].get(k) != settings[k])
        raise PolishError(f"{folder} holds a pretraining with other settings ({', '.join(diff)})"
                          f": give the same ones to resume it, or another --out")
    return saved


def pretrain(env_id: str, out: str | os.PathLike, iterations: int = 1000,
             n_steps: int | None = None, seed: int = 0, normalize: bool = True, env_kwargs=None,
             max_episode_steps: int | None = None, hyperparams: str = "sb3",
             save_every_s: float = 300.0, display: Display | None = None) -> Path:
    """SB3 PPO for ``iterations`` updates of ``n_steps`` env steps with the named hyperparameter
    set (``pretrain_kwargs``); writes ``out/ppo.zip`` (+ ``out/ppo_vecnormalize.pkl``),
    ``out/pretrain.json`` and TensorBoard logs under ``out/tb``. An ``out`` that already holds a
    policy is refused: a pretrained policy is hours of work. Every ``save_every_s`` seconds the
    run is kept in ``out/resume`` and the same command resumes it from there (from the model and
    statistics saved, not bit for bit the run that was cut: the env's state is not saved)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.vec_env import VecNormalize

    if iterations < 1:
        raise PolishError(f"--iterations = {iterations}: must be >= 1")
    kwargs = pretrain_kwargs(env_id, hyperparams, n_steps)
    n_steps = kwargs["n_steps"]
    out = Path(out)
    if (out / "ppo.zip").exists():
        raise PolishError(f"--out {out}: already holds ppo.zip; give another directory")
    settings = {"env": env_id, "iterations": iterations, "seed": seed, "normalize": normalize,
                "hyperparams": hyperparams, "ppo_kwargs": kwargs, "env_kwargs": env_kwargs,
                "max_episode_steps": max_episode_steps}
    resume_dir = out / "resume"
    saved = _read_resume(resume_dir, settings)
    one_torch_thread()
    out.mkdir(parents=True, exist_ok=True)
    display = display or Display()
    venv = _make_vec_env(env_id, 1, seed, env_kwargs, max_episode_steps)
    total = iterations * n_steps
    if saved is None:
        if normalize:
            venv = VecNormalize(venv, norm_obs=True, norm_reward=True)
        model = PPO("MlpPolicy", venv, seed=seed, device="cpu", tensorboard_log=str(out / "tb"),
                    verbose=0, **kwargs)
        done, seconds_before, resumed_at = 0, 0.0, []
    else:
        if normalize:
            venv = VecNormalize.load(str(resume_dir / "ppo_vecnormalize.pkl"), venv)
        model = PPO.load(resume_dir / "ppo.zip", env=venv, device="cpu",
                         tensorboard_log=str(out / "tb"))
        done, seconds_before = saved["timesteps"], saved["seconds"]
        resumed_at = saved.get("resumed_at", []) + [done]
        display.line(f"resuming the pretraining in {resume_dir} at {done:,} of {total:,} steps")
    keeper = PretrainCheckpoint(resume_dir, settings, venv, save_every_s, seconds_before,
                                resumed_at)
    model.learn(total - done, callback=CallbackList([ProgressCallback(total, display), keeper]),
                tb_log_name="pretrain", reset_num_timesteps=saved is None)
    path = out / "ppo.zip"
    # Record the env id where polish-dist looks for it (its VecNormalize file sits beside).
    setattr(model, METADATA_KEY, {"env_id": env_id, "reward_scale": 1.0, "obs_norm": None})
    if normalize:
        venv.save(str(vecnormalize_path(path)))
    model.save(path)  # (last: a ppo.zip present means the pretraining finished)
    seconds = keeper.seconds()
    (out / "pretrain.json").write_text(json.dumps(
        {"env": env_id, "iterations": iterations, "n_steps": n_steps, "timesteps": total,
         "seed": seed, "normalize": normalize, "hyperparams": hyperparams, "ppo_kwargs": kwargs,
         "seconds": seconds, "resumed_at": resumed_at}, indent=1))
    shutil.rmtree(resume_dir, ignore_errors=True)
    display.line(f"pretrained {env_id}: {iterations} PPO iterations ({total:,} steps) in "
                 f"{seconds:.0f}s -> {path}")
    return path


def continue_ppo(init: str | os.PathLike, env_id: str, logdir: str | os.PathLike,
                 seconds: float | None = None, timesteps: int | None = None, n_envs: int = 1,
                 eval_every: int = 1, eval_episodes: int = 10, seed: int = 0,
                 max_episode_steps: int | None = None, display: Display | None = None,
                 eval_seed: int = 1_000_000, eval_every_s: float | None = None,
                 ppo_kwargs: dict | None = None, gate: GateSpec | None = None) -> Path:
    """PPO from the same initial policy, for a wall-clock budget (training time, evaluations
    excluded) and/or a number of real env steps; evaluations go to ``logdir/metrics.jsonl``,
    every ``eval_every`` updates or, given ``eval_every_s``, every that many seconds of
    training. ``ppo_kwargs``: hyperparameters to change (``PPO_KWARGS``); ``gate``: keep an
    update only if it passes POLISH's held-out check, its episodes counted as real steps."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
    from polish_dist.algorithm.rollout import episode_returns

    if seconds is None and timesteps is None:
        raise PolishError("continue_ppo needs a budget: seconds and/or timesteps")
    one_torch_thread()
    logdir = Path(logdir)
    logdir.mkdir(parents=True, exist_ok=True)
    display = display or Display()
    init = Path(init)
    Policy.load_sb3(init)  # a clear error if it isn't an SB3 PPO model
    venv = _make_vec_env(env_id, n_envs, seed, None, max_episode_steps)
    vn_path = vecnormalize_path(init)
    if vn_path.is_file():
        venv = VecNormalize.load(str(vn_path), venv)
        venv.training = True
    n_steps = max(64, 2048 // n_envs)
    ppo_kwargs = dict(ppo_kwargs or {})
    model = PPO.load(init, env=venv, device="cpu", n_steps=n_steps, seed=seed,
                     tensorboard_log=str(logdir / "tb"), **ppo_kwargs)
    eval_env = SnapshotEnv(env_id, max_episode_steps=max_episode_steps)
    validation = None
    if gate is not None:
        from polish_dist.config import validation_first_seed

        gate = replace(gate, seed=validation_first_seed(gate.seed, seed))
        validation = ValidationGate(gate, model, venv,
                                    SnapshotEnv(env_id, max_episode_steps=max_episode_steps),
                                    env_id)

    def evaluate_model(m) -> tuple[float, float]:
        from polish_dist.algorithm.policy import ObsNormalizer

        norm = None
        if isinstance(venv, VecNormalize):  # the statistics PPO uses right now
            norm = ObsNormalizer(venv.obs_rms.mean.copy(), venv.obs_rms.var.copy(),
                                 venv.clip_obs, venv.epsilon)
        policy = Policy(m.policy, env_id, norm)
        returns = episode_returns(eval_env, policy.numpy(), eval_episodes, seed=eval_seed)
        return float(np.mean(returns)), float(np.std(returns))

    metrics = MetricsLog(logdir)
    budget = timesteps if timesteps is not None else 10**12
    cb = ProgressCallback(budget, display, evaluate_model, eval_every, seconds, metrics,
                          stop_at_total=timesteps is not None, eval_every_s=eval_every_s,
                          gate=validation)
    # Iteration 0: the initial policy, as POLISH runs log it.
    mean, std = evaluate_model(model)
    metrics.log(0, {mk.EVAL_RETURN_MEAN: mean, mk.EVAL_RETURN_STD: std,
                    mk.TIME_WALL_CLOCK_S: 0.0, mk.ENV_STEPS_REAL_TOTAL: 0, mk.ENV_STEPS_TOTAL: 0})
    model.learn(budget, callback=cb, tb_log_name="ppo", reset_num_timesteps=True)
    if validation is not None:  # the policy handed back is one the gate kept
        if cb.updates % gate.every:
            validation.check(model)  # (the updates since the last check)
        validation.restore(model)
    cb.log_eval()  # the final policy, unless its update was just evaluated
    model.save(logdir / "ppo.zip")
    if isinstance(venv, VecNormalize):
        venv.save(str(vecnormalize_path(logdir / "ppo.zip")))
    (logdir / "run.json").write_text(json.dumps(
        {"method": "ppo", "env": env_id, "init": str(init), "seconds_budget": seconds,
         "timesteps_budget": timesteps, "n_envs": n_envs, "updates": cb.updates,
         "timesteps": int(model.num_timesteps), "real_env_steps": cb.real_steps(),
         "ppo_kwargs": ppo_kwargs, "seed": seed, "max_episode_steps": max_episode_steps,
         "eval": {"episodes": eval_episodes, "seed": eval_seed},
         "gate": None if gate is None else {**gate.__dict__, "checks": validation.checks,
                                            "kept": validation.kept},
         "software": software(), "finished": True}, indent=1))
    metrics.close()
    venv.close()
    return logdir
