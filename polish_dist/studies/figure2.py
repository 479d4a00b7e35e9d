"""Figure 2: evaluation return against wall-clock, iterations and env steps, for POLISH (t = 32),
behavioural cloning (t = T), DAgger (t = 1, aggregated) and PPO, from the same initial policy,
mean and ±1 std over seeds, one row of panels per env.

Runs live under ``out/<env>/<method>/seed_<s>``; a finished run is read, not run again, and a
partial one is resumed, so the command can be interrupted and re-run, or pointed at runs
finished elsewhere (a cluster) with ``--reuse-only``. A finished run made with other settings
(a search method's config, a PPO run's budget, gate, hyperparameters, seed, episode length or
evaluation) is refused, not read into the figure and not removed. With ``fresh``
(``--fresh-episodes``), the start and every final also run the same fresh episodes
(``studies/fresh.py``, ``figure2_fresh.md``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from polish_dist import metric_keys as mk
from polish_dist.config import Config, config_differences, load_config
from polish_dist.errors import PolishError
from polish_dist.studies import fresh
from polish_dist.studies.cluster_model import model_table
from polish_dist.studies.tables import write_csv
from polish_dist.metrics import Display, read_metrics

# Every method is the same loop from the same policy with the same rollouts, validation and
# evaluation; each changes what its name says.
def _polish(T: int, t: int = 32, **changes) -> dict:
    return {"algo.segment_length": min(t, T), "algo.aggregate": False, **changes}


def _dagger(T: int, **changes) -> dict:
    # at t = 1 the search itself compares its action with the mean action's (h steps + V); the
    # guard would repeat that to T at 2 (T - s) simulated steps per state, tripling the cost
    return {"algo.segment_length": 1, "algo.aggregate": True, "search.guard": "none", **changes}


# the noise control's search: one candidate, the mean action, nothing simulated
_NO_SEARCH = {"search.num_actions": 1, "search.simulations": 0, "search.rollout_steps": 0,
              "search.guard": "none"}

SEGMENT_SWEEP = (4, 8, 16)
SEARCH_METHODS = {
    "polish": _polish,
    "bc": lambda T: {"algo.segment_length": T, "algo.aggregate": False},
    "dagger": _dagger,
    # POLISH between the paper's t = 32 and DAgger's t = 1, everything else POLISH's (the
    # guard as configured): the shorter the segment, the nearer the policy's own states the
    # search's labelled states stay
    **{f"polish_t{t}": (lambda T, t=t: _polish(T, t)) for t in SEGMENT_SWEEP},
    # the controls: no validation; the authors' PPO + search hybrid; and the policy's mean
    # action followed (no search) with targets of Gaussian noise the size of POLISH's shift
    "polish_unvalidated": lambda T: _polish(T, **{"validation.episodes": 0}),
    "hybrid": lambda T: _polish(T, **{"train.ppo_coef": 1.0}),
    "noise": lambda T: _polish(T, **_NO_SEARCH),
    # and the search's own per-state offsets negated: a step of the same size and structure
    # in the opposite direction, under the same validation (the config's own target_scale
    # negated: ``method_config``)
    "flip": _polish,
    # the same two controls of DAgger's t = 1 (each state labelled, every iteration's rows
    # aggregated), the noise as large as the same seed's DAgger step
    "dagger_noise": lambda T: _dagger(T, **_NO_SEARCH),
    "dagger_flip": _dagger,
    # and of each shorter segment (its noise at its own step's size)
    **{f"polish_t{t}_noise": (lambda T, t=t: _polish(T, t, **_NO_SEARCH)) for t in SEGMENT_SWEEP},
    **{f"polish_t{t}_flip": (lambda T, t=t: _polish(T, t)) for t in SEGMENT_SWEEP},
}
# each noise control's subject: the method whose run of the same seed sizes its targets; the
# sign-flip controls read no run (they negate the config's own target_scale)
NOISE_OF = {"noise": "polish", "dagger_noise": "dagger",
            **{f"polish_t{t}_noise": f"polish_t{t}" for t in SEGMENT_SWEEP}}
FLIPS = frozenset({"flip", "dagger_flip", *(f"polish_t{t}_flip" for t in SEGMENT_SWEEP)})
LABELS = {"polish": "POLISH t=32", "bc": "BC (t=T)", "dagger": "DAgger (t=1, aggregated)",
          **{f"polish_t{t}": f"POLISH t={t}" for t in SEGMENT_SWEEP},
          "polish_unvalidated": "POLISH t=32, no validation",
          "hybrid": "POLISH + PPO (the authors' hybrid)",
          "noise": "noise control (no search)",
          "flip": "sign-flip control (the search's offsets negated)",
          "dagger_noise": "DAgger's noise control (t=1, no search)",
          "dagger_flip": "DAgger's sign-flip control (t=1, offsets negated)",
          **{f"polish_t{t}_noise": f"POLISH t={t}'s noise control (no search)"
             for t in SEGMENT_SWEEP},
          **{f"polish_t{t}_flip": f"POLISH t={t}'s sign-flip control (offsets negated)"
             for t in SEGMENT_SWEEP},
          "ppo_steps": "PPO (same real env steps)",
          "ppo_gated": "PPO + POLISH's validation gate (same real env steps)",
          "ppo_small": "PPO, small step (same real env steps)",
          "ppo": "PPO (same wall-clock)"}
COLORS = {"polish": "tab:red", "bc": "tab:blue", "dagger": "tab:green", "ppo": "tab:gray",
          "ppo_steps": "tab:olive", "polish_unvalidated": "tab:pink", "hybrid": "tab:purple",
          "noise": "tab:brown", "flip": "tab:orange", "dagger_noise": "sandybrown",
          "dagger_flip": "gold", "ppo_gated": "tab:cyan", "ppo_small": "black",
          **{f"polish_t{t}": c for t, c in zip(SEGMENT_SWEEP, ("darkred", "indianred",
                                                                "lightcoral"), strict=True)},
          **{f"polish_t{t}_noise": c for t, c in zip(SEGMENT_SWEEP, ("saddlebrown", "peru",
                                                                      "burlywood"), strict=True)},
          **{f"polish_t{t}_flip": c for t, c in zip(SEGMENT_SWEEP, ("darkgoldenrod",
                                                                     "goldenrod",
                                                                     "palegoldenrod"),
                                                     strict=True)}}
# PPO continued from a converged policy with a smaller step (``--ppo-small``; chosen by the sweep
# in docs/results.md, "The strongest PPO")
PPO_SMALL = ["learning_rate=1e-4"]
# PPO continued is evaluated about this many times a run (each evaluation: eval.episodes whole
# episodes, as many steps as several updates)
EVALUATIONS = 40
AXES = [("iteration", "iteration"), (mk.TIME_WALL_CLOCK_S, "wall-clock (s, evaluations excluded)"),
        (mk.ENV_STEPS_REAL_TOTAL, "real env steps (rollouts + validation)"),
        (mk.ENV_STEPS_TOTAL, "env steps, the search's simulated ones included")]
KEYS = {"iteration": "iteration", mk.TIME_WALL_CLOCK_S: "wall_clock_s",
        mk.ENV_STEPS_REAL_TOTAL: "real_env_steps", mk.ENV_STEPS_TOTAL: "env_steps"}


def polish_shift(logdir: Path) -> float:
    """The mean shift a finished POLISH (or DAgger) run trained on (train/trained_shift, in units of the
    policy's std: the search's own, train/target_shift, times train.target_scale; runs made
    before it was logged trained at scale 1): the noise control's size."""
    rows = read_metrics(logdir)
    key = mk.TRAIN_TRAINED_SHIFT if any(mk.TRAIN_TRAINED_SHIFT in r for r in rows) else \
        mk.TRAIN_TARGET_SHIFT
    shifts = [r[key] for r in rows if r.get(key) is not None]
    if not shifts:
        raise PolishError(f"the noise control needs a finished POLISH run with "
                          f"train/target_shift in {logdir}")
    return float(np.mean(shifts))


@dataclass
class Figure2Spec:
    envs: list[str]
    inits: dict[str, str]  # env id -> initial policy .zip
    out: Path
    seeds: list[int]
    configs: dict[str, str]  # env id -> base config file
    overrides: list[str] = field(default_factory=list)
    methods: list[str] = field(default_factory=lambda: ["polish", "bc", "dagger", "ppo"])
    ppo_envs: int = 2
    reuse_only: bool = False
    baseline_seeds: int | None = None  # BC, DAgger and PPO run the first this many seeds
    ppo_small: list[str] = field(default_factory=lambda: list(PPO_SMALL))  # NAME=VALUE
    fresh: fresh.FreshSpec | None = None  # every final on fresh episodes too (studies/fresh.py)


def _finished(logdir: Path, iterations: int) -> bool:
    """All its iterations are in its metrics: what the figure reads (its checkpoints, which
    docs/results doesn't keep, are needed only to resume a run that stopped short)."""
    rows = read_metrics(logdir)
    return bool(rows) and rows[-1]["iteration"] >= iterations


def method_config(spec: Figure2Spec, env_id: str, method: str, seed: int) -> Config:
    """The config ``method``'s run of ``seed`` trains with: the base config and the spec's
    overrides, then what the method changes."""
    base = load_config(spec.configs[env_id], spec.overrides)
    T = base.env.max_episode_steps
    logdir = spec.out / env_id / method / f"seed_{seed}"
    changes = {**SEARCH_METHODS[method](T), "run.seed": seed, "run.logdir": str(logdir),
               "policy.init": spec.inits[env_id]}
    if method in NOISE_OF:  # as large as the same seed's step of its subject, in no direction
        changes["train.target_noise"] = polish_shift(
            spec.out / env_id / NOISE_OF[method] / f"seed_{seed}")
    if method in FLIPS:  # the step as configured (target_scale 4 is -4 here), reversed
        changes["train.target_scale"] = -base.train.target_scale
    return base.replace(**changes)


def run_search_method(spec: Figure2Spec, env_id: str, method: str, seed: int,
                      display: Display) -> Path:
    from polish_dist.api import train

    cfg = method_config(spec, env_id, method, seed)
    logdir = Path(cfg.run.logdir)
    if _finished(logdir, cfg.algo.iterations):
        _same_run(logdir, config_differences(load_config(logdir / "config.yaml"), cfg))
        return logdir
    if spec.reuse_only:
        raise PolishError(f"--reuse-only: no finished run in {logdir}")
    resume = (logdir / "checkpoints").is_dir()
    display.line(f"[figure 2] {env_id} {LABELS[method]} seed {seed}: "
                 f"{'resuming' if resume else 'running'} {cfg.algo.iterations} iterations")
    train(cfg, resume=resume, overwrite=not resume, display=display)
    return logdir


def run_ppo(spec: Figure2Spec, env_id: str, seed: int, budget_s: float | None, display: Display,
            timesteps: int | None = None, method: str = "ppo") -> Path:
    """PPO continued: for a wall-clock budget (``ppo``) or real env steps (``ppo_steps``; with
    POLISH's validation gate on every update, ``ppo_gated``; with ``spec.ppo_small``'s smaller
    step, ``ppo_small``)."""
    from polish_dist.studies.ppo import GateSpec, continue_ppo, parse_ppo_kwargs

    logdir = spec.out / env_id / method / f"seed_{seed}"
    base = load_config(spec.configs[env_id], spec.overrides)
    gate = kwargs = None
    if method == "ppo_gated":  # POLISH's own check, on each update (as on each iteration)
        v = base.validation
        if not v.episodes:
            raise PolishError("figure 2: ppo_gated is PPO under POLISH's validation gate, and "
                              "validation.episodes is 0 (no gate): drop ppo_gated or set it")
        # (the same seed's draws, and the same confirmation)
        gate = GateSpec(v.episodes, v.first_seed(seed), v.z, 1, v.confirm_episodes)
    if method == "ppo_small":
        kwargs = parse_ppo_kwargs(spec.ppo_small)
    done = logdir / "run.json"
    if done.is_file() and json.loads(done.read_text()).get("finished"):
        asked = {"env": env_id, "init": str(spec.inits[env_id]), "n_envs": spec.ppo_envs,
                 "seconds_budget": budget_s, "timesteps_budget": timesteps,
                 "ppo_kwargs": kwargs or {}, "gate": gate and gate.__dict__, "seed": seed,
                 "max_episode_steps": base.env.max_episode_steps,
                 "eval": {"episodes": base.eval.episodes, "seed": base.eval.seed}}
        _same_run(logdir, ppo_differences(json.loads(done.read_text()), asked))
        return logdir
    if spec.reuse_only:
        raise PolishError(f"--reuse-only: no finished PPO run in {logdir}")
    if logdir.exists():
        import shutil

        shutil.rmtree(logdir)  # PPO runs are short and not resumable: start it over
    budget = f"{budget_s:.0f}s of training" if budget_s else f"{timesteps:,} env steps"
    display.line(f"[figure 2] {env_id} {LABELS[method]} seed {seed}: {budget}")
    # about 40 evaluations a run (each costs as many steps as several updates): by steps for a
    # step budget, by training time for a wall-clock one
    every = max(1, (timesteps or 0) // 2048 // EVALUATIONS)
    every_s = budget_s / EVALUATIONS if budget_s and timesteps is None else None
    if gate is not None:
        every = 1  # (an evaluation after each kept or undone update: few updates fit)
    continue_ppo(spec.inits[env_id], env_id, logdir, seconds=budget_s, timesteps=timesteps,
                 n_envs=spec.ppo_envs, eval_episodes=base.eval.episodes, seed=seed,
                 max_episode_steps=base.env.max_episode_steps, display=display,
                 eval_seed=base.eval.seed, eval_every=every, eval_every_s=every_s,
                 ppo_kwargs=kwargs, gate=gate)
    return logdir


# run.json's keys that PPO runs made before them lack
RECORDED_SINCE = ("seed", "max_episode_steps", "eval")


def ppo_differences(recorded: dict, asked: dict) -> list[tuple[str, object, object]]:
    """``(key, recorded, asked)`` for each of ``asked``'s settings that a finished PPO run's
    ``run.json`` records otherwise. Runs from before a setting was recorded ran its default:
    no hyperparameter changed (``ppo_kwargs`` None), no confirmation (``gate.confirm``); the
    seed, the episode length and the evaluation's settings, recorded since, are unknown for
    the runs before (taken as asked: the figure's command has set them from the config)."""
    out = []
    for key, want in asked.items():
        if key in RECORDED_SINCE and key not in recorded:
            continue
        have = recorded.get(key)
        if key == "ppo_kwargs":
            have = have or {}
        if key == "gate" and have is not None and want is not None:
            have = {"confirm": 0, **{k: have[k] for k in have if k not in ("checks", "kept")}}
        if have != want:
            out.append((key, have, want))
    return out


def _same_run(logdir: Path, differences: list[tuple[str, object, object]]) -> None:
    """A finished run is read only if it is the run this figure asks for; another one is
    refused, not mixed into the figure and not removed (it is finished work)."""
    if differences:
        key, have, want = differences[0]
        raise PolishError(f"{logdir} is a finished run with {key} = {have!r}, where this "
                          f"figure asks {want!r}: give another --out, or move that run away")


def finished_runs(out: Path, env_id: str) -> list[dict]:
    """The rows of every finished run of ``env_id`` under ``out``, any method and seed (a
    search method's run: all the iterations its config.yaml asks for; PPO's: its run.json
    says finished)."""
    rows = []
    for method in LABELS:
        for logdir in sorted((out / env_id / method).glob("seed_*")):
            seed = int(logdir.name.removeprefix("seed_"))
            if method.startswith("ppo"):
                done = logdir / "run.json"
                if not (done.is_file() and json.loads(done.read_text()).get("finished")):
                    continue
            elif not ((logdir / "config.yaml").is_file() and _finished(
                    logdir, load_config(logdir / "config.yaml").algo.iterations)):
                continue
            rows += _rows(env_id, method, seed, read_metrics(logdir))
    return rows


def run_figure2(spec: Figure2Spec, display: Display | None = None) -> dict:
    """Runs (or reads) each method's seeds and writes the figure and tables; with
    ``reuse_only``, the figure and tables of every finished run under ``spec.out`` for the
    envs (any method, any seed), running nothing."""
    display = display or Display()
    if spec.reuse_only:
        rows = [r for env_id in spec.envs for r in finished_runs(spec.out, env_id)]
        if not rows:
            raise PolishError(f"--reuse-only: no finished run under {spec.out} for "
                              f"{', '.join(spec.envs)}")
        return _written(spec, rows, display)
    rows = []
    n_base = spec.baseline_seeds if spec.baseline_seeds is not None else len(spec.seeds)
    if "polish" not in spec.methods and n_base == 0:
        raise PolishError(f"--methods {' '.join(spec.methods)} with --baseline-seeds 0 runs "
                          "nothing: every method but polish runs the first --baseline-seeds "
                          "of --seeds")
    for env_id in spec.envs:
        for i, seed in enumerate(spec.seeds):
            budget = steps = None
            for method in [m for m in spec.methods if not m.startswith("ppo")]:
                if method != "polish" and i >= n_base:
                    continue
                logdir = run_search_method(spec, env_id, method, seed, display)
                metrics = read_metrics(logdir)
                rows += _rows(env_id, method, seed, metrics)
                if method == "polish":
                    budget = metrics[-1][mk.TIME_WALL_CLOCK_S]
                    steps = real_env_steps(metrics)[-1]
            if i >= n_base:
                continue
            for method in [m for m in spec.methods if m.startswith("ppo")]:
                if budget is None:
                    raise PolishError("PPO's budgets come from the POLISH run: include the "
                                      "'polish' method")
                logdir = (run_ppo(spec, env_id, seed, budget, display) if method == "ppo" else
                          run_ppo(spec, env_id, seed, None, display, timesteps=steps,
                                  method=method))
                rows += _rows(env_id, method, seed, read_metrics(logdir))
    return _written(spec, rows, display)


def _written(spec: Figure2Spec, rows: list[dict], display: Display) -> dict:
    """The figure and its tables; with ``spec.fresh``, every final on the fresh episodes too
    (``studies/fresh.py``: ``figure2_fresh.md``)."""
    result = write_figure2(rows, spec.out)
    if spec.fresh is not None:
        result["fresh"] = fresh_finals(spec, rows, display)
        (spec.out / "figure2_fresh.md").write_text(result["fresh"])
    return result


def fresh_finals(spec: Figure2Spec, rows: list[dict], display: Display) -> str:
    """Each run of ``rows`` and the initial policy on the spec's fresh episodes (read back
    where written before, else run: a run whose final policy was not kept is left out, and
    said so)."""
    finals, starts = {}, {}
    for env_id in sorted({r["env"] for r in rows}):
        f = fresh.FreshSpec(spec.fresh.episodes, spec.fresh.seed,
                            load_config(spec.configs[env_id], spec.overrides).env.max_episode_steps)
        starts[env_id] = fresh.start_returns(spec.out / env_id, spec.inits.get(env_id), env_id, f)
        if starts[env_id] is None:
            display.line(f"[figure 2] fresh episodes: no start policy for {env_id} (give "
                         "--init): its finals are not paired with it")
        for method, seed in sorted({(r["method"], r["seed"]) for r in rows
                                    if r["env"] == env_id}):
            logdir = spec.out / env_id / method / f"seed_{seed}"
            path = fresh.final_path(logdir, f)
            policy = None if path.is_file() else fresh.final_policy(logdir, method)
            if policy is not None:
                display.line(f"[figure 2] {env_id} {LABELS[method]} seed {seed}: its final "
                             f"on {f.episodes} fresh episodes")
            got = fresh.fresh_returns(path, policy, env_id, f)
            if got is None:
                display.line(f"[figure 2] fresh episodes: {logdir} kept neither {path.name} "
                             "nor its final policy: left out")
                continue
            finals.setdefault((env_id, method), {})[seed] = got
    return fresh.fresh_table(finals, starts, LABELS, spec.fresh)


def real_env_steps(metrics: list[dict]) -> list[int]:
    """A run's real env steps so far at each of its rows: its rollouts and validation episodes
    (PPO: its own steps). Runs logged before validation was counted: their rollouts alone."""
    out, rollouts = [], 0
    for r in metrics:
        rollouts += r.get(mk.ENV_STEPS_ROLLOUT, 0)
        out.append(int(r.get(mk.ENV_STEPS_REAL_TOTAL, rollouts)))
    return out


def _rows(env_id, method, seed, metrics: list[dict]) -> list[dict]:
    return [{"env": env_id, "method": method, "seed": seed, "iteration": r["iteration"],
             "wall_clock_s": r.get(mk.TIME_WALL_CLOCK_S, 0.0), "real_env_steps": real,
             "env_steps": r.get(mk.ENV_STEPS_TOTAL, 0),
             "accepted": r.get(mk.TRAIN_ACCEPTED),
             # PPO under the gate: its checks so far and those kept
             "checks": r.get(mk.TRAIN_VALIDATION_CHECKS), "kept": r.get(mk.TRAIN_VALIDATION_KEPT),
             "eval_return_mean": r.get(mk.EVAL_RETURN_MEAN),
             "eval_return_std": r.get(mk.EVAL_RETURN_STD)}
            for r, real in zip(metrics, real_env_steps(metrics))]


def _curves(rows: list[dict], axis: str, points: int = 60) -> list[dict]:
    """Mean and std over seeds. Iterations align exactly; wall-clock and env steps are put on a
    common grid up to the shortest seed's end (each seed's curve is a step function: the last
    evaluation before x)."""
    key = KEYS[axis]
    out = []
    groups = {}
    for r in rows:
        if r["eval_return_mean"] is None or not np.isfinite(r["eval_return_mean"]):
            continue
        groups.setdefault((r["env"], r["method"]), {}).setdefault(r["seed"], []).append(r)
    for (env_id, method), by_seed in sorted(groups.items()):
        series = {s: sorted(v, key=lambda r: r[key]) for s, v in by_seed.items()}
        if key == "iteration":
            xs = sorted(set.intersection(*[{r["iteration"] for r in v} for v in series.values()]))
            grid = [(x, [next(r["eval_return_mean"] for r in v if r["iteration"] == x)
                         for v in series.values()]) for x in xs]
        else:
            end = min(v[-1][key] for v in series.values())
            xs = np.linspace(0, end, points) if end > 0 else [0.0]
            grid = []
            for x in xs:
                ys = []
                for v in series.values():
                    before = [r for r in v if r[key] <= x + 1e-9]
                    ys.append((before[-1] if before else v[0])["eval_return_mean"])
                grid.append((float(x), ys))
        for x, ys in grid:
            out.append({"env": env_id, "method": method, "axis": key, "x": x,
                        "mean": float(np.mean(ys)), "std": float(np.std(ys)), "seeds": len(ys)})
    return out


def write_figure2(rows: list[dict], out: Path) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "figure2_runs.csv", rows)
    curves = [c for axis, _ in AXES for c in _curves(rows, axis)]
    write_csv(out / "figure2.csv", curves)
    envs = sorted({r["env"] for r in rows})
    fig, axes = plt.subplots(len(envs), len(AXES), figsize=(5 * len(AXES), 3.8 * len(envs)),
                             squeeze=False)
    for i, env_id in enumerate(envs):
        for j, (axis, label) in enumerate(AXES):
            ax = axes[i][j]
            key = KEYS[axis]
            for method in LABELS:
                pts = [c for c in curves if c["env"] == env_id and c["method"] == method
                       and c["axis"] == key]
                if not pts:
                    continue
                if method.startswith("ppo") and key == "iteration":
                    continue  # PPO's updates are not POLISH iterations
                x = np.array([p["x"] for p in pts])
                m = np.array([p["mean"] for p in pts])
                s = np.array([p["std"] for p in pts])
                ax.plot(x, m, label=f"{LABELS[method]} (n={pts[0]['seeds']})",
                        color=COLORS[method], drawstyle="steps-post" if key != "iteration"
                        else "default")
                ax.fill_between(x, m - s, m + s, color=COLORS[method], alpha=0.2,
                                step="post" if key != "iteration" else None)
            ax.set_xlabel(label)
            ax.set_ylabel("evaluation return")
            ax.set_title(env_id)
            ax.grid(alpha=0.3)
            if key in ("env_steps", "real_env_steps"):
                ax.set_xscale("symlog", linthresh=1e4)
            ax.legend(fontsize=8, loc="best")
    fig.suptitle("Figure 2: evaluation return, mean ± 1 std over seeds")
    fig.tight_layout()
    fig.savefig(out / "figure2.png", dpi=120)
    plt.close(fig)
    table = final_table(rows) + "\n" + comparisons_table(rows)
    for env_id in envs:  # where both POLISH and PPO (same real env steps) runs exist
        seeds = sorted({r["seed"] for r in rows if r["env"] == env_id
                        and r["method"] == "ppo_steps"})
        if seeds:
            table += ("\nModelled on 32 workers (studies/cluster_model.py):\n\n"
                      + model_table(out, env_id, seeds, 32))
    (out / "figure2.md").write_text(table)
    return {"png": out / "figure2.png", "csv": out / "figure2.csv", "table": table}


def final_table(rows: list[dict]) -> str:
    """One line per env and method: the final evaluation (mean ± std over seeds, and each
    seed's), its change over the initial policy, updates kept, wall-clock, real and all env
    steps."""
    lines = ["| env | method | seeds | final eval return (mean ± population std over seeds) | "
             "change | per seed | updates kept | wall-clock (s) | real env steps | all env steps |",
             "| --- | --- | ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: |"]
    groups = {}
    for r in rows:
        if r["eval_return_mean"] is not None and np.isfinite(r["eval_return_mean"]):
            groups.setdefault((r["env"], r["method"]), {}).setdefault(r["seed"], []).append(r)
    for (env_id, method), by_seed in sorted(groups.items(), key=lambda kv: (
            kv[0][0], list(LABELS).index(kv[0][1]))):
        runs = [sorted(v, key=lambda r: r["iteration"]) for _, v in sorted(by_seed.items())]
        finals = [v[-1]["eval_return_mean"] for v in runs]
        starts = [v[0]["eval_return_mean"] for v in runs]
        kept = [sum(1 for r in v if r["accepted"]) for v in runs]
        judged = [sum(1 for r in v if r["accepted"] is not None) for v in runs]
        if all(v[-1].get("checks") is not None for v in runs):  # PPO under the gate
            kept, judged = [v[-1]["kept"] for v in runs], [v[-1]["checks"] for v in runs]
        change = 100 * (np.mean(finals) / np.mean(starts) - 1) if np.mean(starts) else np.nan
        kept_txt = (f"{np.mean(kept):.1f} of {np.mean(judged):.0f}" if any(judged) else "all")
        lines.append(
            f"| {env_id} | {LABELS[method]} | {len(runs)} | {np.mean(finals):.1f} ± "
            f"{np.std(finals):.1f} | {change:+.1f}% | {', '.join(f'{x:.0f}' for x in finals)} | "
            f"{kept_txt} | {np.mean([v[-1]['wall_clock_s'] for v in runs]):.0f} | "
            f"{np.mean([v[-1]['real_env_steps'] for v in runs]):,.0f} | "
            f"{np.mean([v[-1]['env_steps'] for v in runs]):,.0f} |")
    return "\n".join(lines) + "\n"


def _finals(rows: list[dict]) -> dict:
    """(env, method) -> {seed: its final evaluation}."""
    out: dict = {}
    for r in sorted(rows, key=lambda r: r["iteration"]):
        if r["eval_return_mean"] is not None and np.isfinite(r["eval_return_mean"]):
            out.setdefault((r["env"], r["method"]), {})[r["seed"]] = r["eval_return_mean"]
    return out


def comparisons_table(rows: list[dict], against: str | None = None) -> str:
    """``against`` (default: ``stats.subject`` of the rows' methods) against every other method
    of the same env, on the final evaluations over seeds: the difference of the means with
    its 95% interval and Welch's p, and what may be claimed of it (``studies/stats.py``:
    "established" only at p < 0.05)."""
    from polish_dist.studies.stats import comparison_lines, subject

    against = against or subject((r["method"] for r in rows), LABELS)
    lines = comparison_lines(_finals(rows), LABELS, against,
                             f"{LABELS[against]} against each other method (final evaluations "
                             "over seeds; Welch's t-test, 95% interval of the difference of "
                             "means):")
    return "\n".join(lines) + "\n"
