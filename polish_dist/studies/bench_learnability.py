"""``polish-dist bench expert --learnability``: how much of the expert a student could learn.

Three measurements (``algorithm/learnability.py``, ``algorithm/distillation.py``), each against
the policy's mean action:

- (a) the systematic share of the expert's deviation from the mean, for its taken action and its
  training target, at ``states`` states of the policy's own sampled rollouts (seeds 4000000+,
  as ``bench expert``'s segments), each searched with ``seeds`` seeds;
- (b) the denoised expert: the mean action plus the seed-averaged target deviation, for whole
  episodes from the reset seeds ``bench expert`` uses (3000000+), beside the mean action from
  the same resets;
- (c) the distillation ceiling: the policy's mean regressed onto ``distill_episodes`` whole
  episodes of the expert (reset seeds 6000000+; the last held out), then ``dagger_rounds``
  rounds of DAgger (the student's own episodes, seeds 6100000+, labelled by the expert), the
  student's whole-episode return after each round on the same resets as (b); the student fitted
  at each of ``learning_rates``, the best on the held-out episode kept. The expert's and each
  round's episodes are kept as they end, so a rerun fits again without searching again.
  With ``distill_from="denoised"`` the student is trained on (b)'s episodes instead, each state
  labelled with the target averaged over the seeds (the last episode held out), its DAgger
  rounds labelled the same way, and it is evaluated from the resets after (b)'s: it never
  meets a reset it was trained on.
- With ``perturb`` > 0, (b) and (c) label with the expert searching its own copy of each state
  (N(0, perturb^2) on qpos and qvel, ``learnability.in_neighbourhood``), as (a) draws its
  copies: does the expert's gain survive in what a smooth function of the state could carry?

Each work item is seeded by what it is, so the figures don't depend on ``jobs``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from polish_dist.config import Config
from polish_dist.metrics import Display
from polish_dist.seeds import derive_seed
from polish_dist.studies.bench_expert import (EPISODE_SEEDS, ROLLOUT_SEEDS, interval,
                                              load_env_and_policy, pick)

DISTILL_SEEDS = 6_000_000
DAGGER_SEEDS = 6_100_000
RESCUE_SEEDS = 6_200_000
SPREAD_SEEDS = 6_300_000
# the resets a residual scale is chosen on: none a label, an evaluation or a DAgger round uses
SCALE_SEEDS = 6_600_000
# the control's copy of the state in the rescue measurement, where --perturb gives none
RESCUE_SCALE = 1e-3
# the student's learning rates, the best on held-out states kept (``_best_fit``)
DISTILL_LEARNING_RATES = (1e-3, 1e-4, 1e-5)

_WORKER: dict = {}


def _setup(config: Config, init: str, perturb: float = 0.0) -> None:
    from polish_dist.algorithm.learnability import in_neighbourhood, search_choice

    env, policy = load_env_and_policy(config, init)
    fast = policy.numpy()
    expert = search_choice(fast, config.search, config.train.target_spec())
    # the labeller of the denoised episodes and the distillation: with perturb, each call
    # searches its own copy of the state (the shares draw theirs in ``deviations``)
    _WORKER.update(config=config, env=env, policy=policy, numpy=fast, expert=expert,
                   labeller=in_neighbourhood(expert, fast, perturb) if perturb > 0 else expert)


def _states(rollouts: int, n: int) -> list:
    from polish_dist.algorithm.rollout import rollout

    states = []
    for j in range(rollouts):
        states += rollout(_WORKER["env"], _WORKER["numpy"], 1, ROLLOUT_SEEDS + j).starts
    return pick(states, n)


def _deviations(item) -> dict:
    from polish_dist.algorithm.learnability import deviations

    i, state, seeds, perturb = item
    w = _WORKER
    d = deviations(w["env"], w["numpy"], w["expert"], [state],
                   [[derive_seed(0, "learnability", i, j) for j in range(seeds)]], perturb)
    return {"taken": d["taken"][0], "target": d["target"][0], "env_steps": d["env_steps"]}


def _denoised(item) -> dict:
    from polish_dist.algorithm.expert import mean_action_episode
    from polish_dist.algorithm.learnability import denoised_episode

    seed, seeds = item
    w = _WORKER
    base = mean_action_episode(w["env"], w["numpy"], seed)
    e = denoised_episode(w["env"], w["numpy"], w["labeller"], seed,
                         lambda n: [derive_seed(seed, "denoised", n, j) for j in range(seeds)])
    return {"seed": seed, "mean_action_return": base.episode_return,
            "mean_action_length": base.length, "denoised_return": e.episode_return,
            "denoised_length": e.length, "denoised_fell": e.fell,
            "env_steps_per_step": e.env_steps / e.length, "obs": e.obs, "targets": e.targets}


def _expert_episode(seed: int):
    from polish_dist.algorithm.distillation import expert_episode_data

    w = _WORKER
    return expert_episode_data(w["env"], w["labeller"], seed,
                               lambda n: derive_seed(seed, "distill", n))


def _student_episode(item):
    from polish_dist.algorithm.distillation import copy_policy, student_episode, widen
    from polish_dist.algorithm.learnability import seed_averaged

    # label: 0 the student alone; 1 each state labelled by the expert; S > 1 by the expert's
    # target averaged over S seeds
    weights, seed, label, width = item
    w = _WORKER
    if width:  # (a widened student: its shape first, then its weights)
        student = widen(w["policy"], width)
        student.set_weights(weights)
    else:
        student = copy_policy(w["policy"], weights)
    if not label:
        return student_episode(w["env"], student.numpy(), seed)
    expert = w["labeller"] if label == 1 else seed_averaged(w["labeller"], label)
    return student_episode(w["env"], student.numpy(), seed, expert,
                           lambda n: derive_seed(seed, "dagger", n))


def _rescue(item) -> dict:
    """One reset's early end, if it has one, and the two tries at keeping it up."""
    from polish_dist.algorithm.learnability import rescue, seed_averaged
    from polish_dist.algorithm.policy import Policy

    seed, notice, actor_path, seeds, scale = item
    w = _WORKER
    if actor_path is None:
        actor = w["numpy"]
    else:  # (loaded once per process)
        if w.get("actor_path") != actor_path:
            w.update(actor_path=actor_path, actor=Policy.load_sb3(actor_path).numpy())
        actor = w["actor"]
    r = rescue(w["env"], actor, seed_averaged(w["labeller"], seeds), seed, notice, scale=scale)
    return {"seed": seed, "ended_early": False} if r is None else {"ended_early": True,
                                                                   **asdict(r)}


def _spreads(item) -> np.ndarray:
    """The action spread (``learnability.action_spread``, ``candidates`` of them) at each of
    a label file's states, each rebuilt from its observation."""
    from polish_dist.algorithm.learnability import action_spread

    obs, name, candidates = item
    w = _WORKER
    if w.get("spread_candidates") != candidates:
        w.update(spread_candidates=candidates, spread=action_spread(
            w["numpy"], replace(w["config"].search, num_actions=candidates)))
    env = w["env"]
    return np.array([w["spread"](env, env.state_from_obs(o), derive_seed(SPREAD_SEEDS, name, i))[0]
                     for i, o in enumerate(obs)])


def _spread_path(labels, candidates: int) -> Path | None:
    """Where a label file's spreads are kept: beside it (``<name>.spread_K<candidates>.npy``);
    labels not read from a file are not kept."""
    if not labels.source:
        return None
    src = Path(labels.source)
    return src.with_name(f"{src.stem}.spread_K{candidates}.npy")


def _label_spreads(pool, parts: list, candidates: int, display: Display) -> list[np.ndarray]:
    """Each labelled part's action spreads, searched where not already kept beside its file
    (one search per state, the files in parallel; each written whole as it ends)."""
    paths = [_spread_path(p, candidates) for p in parts]
    todo = [i for i, path in enumerate(paths) if path is None or not path.is_file()]
    if todo:
        display.line(f"[distillation] action spreads of {sum(len(parts[i]) for i in todo)} "
                     f"states ({candidates} candidates each), {len(parts) - len(todo)} of "
                     f"{len(parts)} files already kept")
    found = {}
    names = [f"{Path(p.source).parent.name}/{Path(p.source).stem}" if p.source else f"part_{i}"
             for i, p in enumerate(parts)]
    for i, spreads in zip(todo, pool.map(_spreads, [(parts[i].obs, names[i], candidates)
                                                     for i in todo])):
        found[i] = spreads
        if paths[i] is not None:
            import io

            from polish_dist.checkpoint import atomic_write

            buffer = io.BytesIO()
            np.save(buffer, spreads)
            atomic_write(paths[i], buffer.getvalue())
    return [found[i] if i in found else np.load(paths[i]) for i in range(len(parts))]


def _weighted(parts: list, spreads: list[np.ndarray], scale: float, clip: float) -> list:
    from polish_dist.algorithm.distillation import loss_weights

    return [replace(p, weights=loss_weights(s, scale, clip)) for p, s in zip(parts, spreads)]


def rescue_summary(rows: list[dict]) -> dict:
    """How many early ends the expert kept up against the control (a nearby copy, the actor
    alone), paired by end: McNemar's exact test on the ends where the two differ."""
    from scipy import stats

    ends = [r for r in rows if r["ended_early"]]
    both = [(r["expert_kept_up"], r["control_kept_up"]) for r in ends]
    expert_only = sum(e and not c for e, c in both)
    control_only = sum(c and not e for e, c in both)
    differ = expert_only + control_only
    p = float(stats.binomtest(expert_only, differ, 0.5).pvalue) if differ else 1.0
    return {"episodes": len(rows), "ends": len(ends),
            "expert_kept_up": sum(e for e, _ in both), "control_kept_up": sum(c for _, c in both),
            "expert_only": expert_only, "control_only": control_only, "p": p,
            "median_end": float(np.median([r["end"] for r in ends])) if ends else float("nan")}


def bench_learnability(config: Config, init: str, out: Path, states: int = 150, seeds: int = 4,
                       rollouts: int = 8, denoised_episodes: int = 3, distill_episodes: int = 0,
                       dagger_rounds: int = 0, dagger_episodes: int = 3,
                       eval_episodes: int = 10, epochs: int = 100,
                       learning_rates: tuple[float, ...] = DISTILL_LEARNING_RATES,
                       perturb: float = 0.0, distill_from: str = "expert",
                       student_width: int | None = None, residuals: int = 0,
                       rescue_notice: int = 0, rescue_episodes: int = 200,
                       rescue_actor: str | None = None, weigh_by: str = "none",
                       spread_candidates: int = 32, weight_clip: float = 5.0,
                       residual_scales: tuple[float, ...] = (), scale_episodes: int = 0,
                       jobs: int = 1, display: Display | None = None) -> dict:
    display = display or Display()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _setup(config, init, perturb)
    if distill_from == "kept" and dagger_rounds:
        from polish_dist.errors import PolishError

        raise PolishError(f"--distill-from kept with --dagger-rounds {dagger_rounds}: the kept "
                          "rounds are its data; give --dagger-rounds 0")
    if residual_scales and not residuals:
        from polish_dist.errors import PolishError

        raise PolishError("--residual-scales scales a residual student's correction: give "
                          "--residuals N as well")
    if residuals:  # (a shape it can't take refused before any search)
        from polish_dist.algorithm.distillation import residual_width

        residual_width(_WORKER["policy"], student_width or 1, residuals)
    elif student_width:
        from polish_dist.algorithm.distillation import widen

        widen(_WORKER["policy"], student_width)
    s: dict = {"env": config.env.id, "T": config.env.max_episode_steps, "init": str(init),
               "search": config.search.to_dict(), "target": asdict(config.train.target_spec())}
    # what the kept episodes were made with; the neighbourhood only where there is one, so
    # the stores made before it existed still match
    made = {k: s[k] for k in ("env", "T", "init", "search", "target")}
    if perturb > 0:
        made["perturb"] = s["perturb"] = perturb
    with ProcessPoolExecutor(max(1, jobs), initializer=_setup,
                             initargs=(config, init, perturb)) as pool:
        if states:
            rows = list(pool.map(_deviations, [(i, st, seeds, perturb) for i, st in
                                               enumerate(_states(rollouts, states))]))
            s["shares"] = {**shares(rows, seeds), "perturb": perturb}
            display.line(f"[learnability] {len(rows)} states x {seeds} seeds: systematic share "
                         f"taken {s['shares']['taken']:.2f}, target {s['shares']['target']:.2f}")
        if denoised_episodes:
            eps = _resumable(pool, _denoised, out / "denoised",
                             [(EPISODE_SEEDS + e, seeds) for e in range(denoised_episodes)],
                             made, display, DENOISED)
            s["denoised"] = paired(eps, "denoised_return")
            s["denoised"]["episodes"] = eps
            display.line(f"[learnability] denoised expert {s['denoised']['b']:.1f} against the "
                         f"mean action {s['denoised']['a']:.1f} over {len(eps)} episodes")
        if distill_episodes or distill_from != "expert":
            s["distillation"] = _distill(
                pool, made, out,
                distill_episodes, dagger_rounds, dagger_episodes, eval_episodes, epochs,
                learning_rates, display, seeds if distill_from != "expert" else 1,
                student_width, residuals, kept=distill_from == "kept",
                weighting={"by": "spread", "candidates": spread_candidates, "clip": weight_clip}
                if weigh_by == "spread" else None,
                scaling={"scales": list(residual_scales),
                         "episodes": scale_episodes or eval_episodes}
                if residual_scales else None)
        if rescue_notice:
            scale = perturb if perturb > 0 else RESCUE_SCALE
            actor = str(Path(rescue_actor).resolve()) if rescue_actor else None
            rows = _resumable(pool, _rescue, out / f"rescue_{rescue_notice}",
                              [(RESCUE_SEEDS + e, rescue_notice, actor, seeds, scale)
                               for e in range(rescue_episodes)],
                              {**made, "label_seeds": seeds, "notice": rescue_notice,
                               "control_scale": scale, "actor": actor or "the policy"},
                              display, name=lambda item: str(item[0]))
            s["rescue"] = {**rescue_summary(rows), "notice": rescue_notice, "hold": 20,
                           "after": 100, "control_scale": scale,
                           "actor": rescue_actor or "the policy", "rows": rows}
            g = s["rescue"]
            display.line(f"[rescue] {g['ends']} early ends in {g['episodes']} episodes: the "
                         f"expert kept {g['expert_kept_up']} up, the control "
                         f"{g['control_kept_up']} (p = {g['p']:.3g})")
    (out / "learnability.json").write_text(json.dumps(s, indent=1, default=float))
    table = format_learnability(s)
    (out / "learnability.md").write_text(table)
    return {"summary": s, "table": table, "out": out}


def _resumable(pool, fn, folder: Path, items: list, settings: dict,
               display: Display, codec: "_Codec | None" = None, name=None) -> list:
    """``pool.map(fn, items)``, each result kept in ``folder`` as it comes (an episode of the
    denoised expert can take an hour): a rerun with the same settings computes only what is
    missing. A folder of results made with other settings is refused, not mixed in."""
    codec = codec or JSON_ROWS
    name = name or _item_name
    folder.mkdir(parents=True, exist_ok=True)
    made_with = folder / "settings.json"
    if not _made_with(folder, settings):
        made_with.write_text(json.dumps(json.loads(json.dumps(settings, default=float)),
                                        indent=1))
    done = {p.name[:-len(codec.suffix)]: codec.load(p) for p in folder.glob(f"*{codec.suffix}")
            if p != made_with}
    todo = [it for it in items if name(it) not in done]
    if done:
        display.line(f"[learnability] {len(items) - len(todo)} of {len(items)} already in "
                     f"{folder}")
    for item, row in zip(todo, pool.map(fn, todo)):
        path = folder / f"{name(item)}{codec.suffix}"
        tmp = path.with_name(path.name + ".tmp")
        codec.save(tmp, row)
        tmp.rename(path)  # (whole or absent: a kill mid-write leaves no half result)
        done[name(item)] = codec.load(path)
    return [done[name(it)] for it in items]


def _made_with(folder: Path, settings: dict) -> bool:
    """Whether ``folder`` holds kept results (its ``settings.json``); refused when they were made
    with other settings than ``settings``, which they would be mixed with."""
    from polish_dist.errors import PolishError

    made_with = folder / "settings.json"
    if not made_with.is_file():
        return False
    if not _same_settings(json.loads(made_with.read_text()),
                          json.loads(json.dumps(settings, default=float))):
        raise PolishError(f"{folder} holds results made with other settings: use another --out")
    return True


def _same_settings(made: dict, wanted: dict) -> bool:
    """Whether results made with ``made`` are what ``wanted`` would make. A search setting
    added since they were made (absent from ``made``) must hold its default, the value that
    reproduces the search they came from."""
    from polish_dist.algorithm.search.settings import SearchConfig

    # DAgger stores made before kept how many episodes evaluate the students, which never
    # changed what they hold
    made = {k: v for k, v in made.items() if k != "eval_episodes"}
    if "search" in made and "search" in wanted:
        defaults = json.loads(json.dumps(SearchConfig().to_dict(), default=float))
        added = set(wanted["search"]) - set(made["search"])
        if any(wanted["search"][k] != defaults[k] for k in added):
            return False
        wanted = {**wanted, "search": {k: v for k, v in wanted["search"].items()
                                       if k not in added}}
    return made == wanted


class _Codec:
    def __init__(self, suffix: str, save, load):
        self.suffix, self.save, self.load = suffix, save, load


def _save_json(path: Path, row) -> None:
    path.write_text(json.dumps(row, default=float))


def _save_labelled(path: Path, data) -> None:
    with open(path, "wb") as f:  # (a file object: np.savez would add .npz to the .tmp name)
        np.savez(f, obs=data.obs, targets=data.targets, episode_return=data.episode_return,
                 env_steps=data.env_steps)


def _load_labelled(path: Path):
    from polish_dist.algorithm.distillation import Labelled

    with np.load(path) as z:
        return Labelled(z["obs"], z["targets"], float(z["episode_return"]), int(z["env_steps"]),
                        source=str(path))


def _labels_path(path: Path) -> Path:
    """Where a denoised episode's labelled states lie beside its row (``<name>.json``, or the
    ``.json.tmp`` it is written as)."""
    return path.with_name(path.name.split(".json")[0] + ".npz")


def _save_denoised(path: Path, row: dict) -> None:
    """A denoised episode: its row as JSON and, beside it, its states and seed-averaged
    targets (written first, so a row on disk always has whole labels)."""
    from polish_dist.algorithm.distillation import Labelled

    labels = _labels_path(path)
    tmp = labels.with_name(labels.name + ".tmp")
    _save_labelled(tmp, Labelled(row["obs"], row["targets"], row["denoised_return"]))
    tmp.rename(labels)
    _save_json(path, {k: v for k, v in row.items() if k not in ("obs", "targets")})


JSON_ROWS = _Codec(".json", _save_json, lambda p: json.loads(p.read_text()))
LABELLED = _Codec(".npz", _save_labelled, _load_labelled)
DENOISED = _Codec(".json", _save_denoised, JSON_ROWS.load)


def _item_name(item) -> str:
    return "_".join(str(x) for x in item) if isinstance(item, tuple) else str(item)


def shares(rows: list[dict], seeds: int) -> dict:
    from polish_dist.algorithm.learnability import systematic_share

    out = {"states": len(rows), "seeds": seeds,
           "env_steps_per_call": float(np.mean([r["env_steps"] for r in rows]) / seeds)}
    for kind in ("taken", "target"):
        d = np.stack([r[kind] for r in rows])
        out[kind] = systematic_share(d)
        # the deviation's size (policy stds, RMS per dim), and of its seed-average
        out[f"{kind}_rms"] = float(np.sqrt(np.mean(d ** 2)))
        out[f"{kind}_mean_rms"] = float(np.sqrt(np.mean(d.mean(axis=1) ** 2)))
    return out


def paired(rows: list[dict], key: str) -> dict:
    """The mean action (a) against ``key`` (b) on the same resets: means, the paired
    difference's 95% interval and the gain in percent."""
    a = np.array([r["mean_action_return"] for r in rows])
    b = np.array([r[key] for r in rows])
    diff, ci = interval(b - a)
    return {"n": len(rows), "a": float(a.mean()), "b": float(b.mean()), "diff": diff,
            "diff_ci": ci, "gain_pct": float(100 * diff / abs(a.mean())) if a.mean() else 0.0,
            "ahead": int(np.sum(b > a)), "behind": int(np.sum(b < a))}


def _denoised_labels(out: Path, settings: dict) -> tuple[list, list[dict]]:
    """The denoised episodes under ``out/denoised`` that kept their labelled states (in reset
    order), and their rows; refused when they were made with other settings or fewer than two
    have labels (one to train on, one held out)."""
    from polish_dist.errors import PolishError

    folder = out / "denoised"
    if not _made_with(folder, settings):
        raise PolishError(f"--distill-from denoised: no denoised episodes in {folder} (run "
                          "--denoised-episodes with this --out first)")
    found = sorted(((json.loads(p.read_text()), p) for p in folder.glob("*.json")
                    if p.name != "settings.json" and _labels_path(p).is_file()),
                   key=lambda row_path: row_path[0]["seed"])
    if len(found) < 2:
        raise PolishError(f"--distill-from denoised: {len(found)} denoised episode(s) in "
                          f"{folder} kept their states; need 2 (one held out)")
    return [_load_labelled(_labels_path(p)) for _, p in found], [row for row, _ in found]


# what a DAgger round's settings say of the student that visited its states, not of its labels
_FITTING_KEYS = ("epochs", "learning_rates", "expert_episodes", "student_width", "residuals",
                 "weighting")


def _kept_rounds(out: Path, settings: dict, label_seeds: int) -> list[tuple[str, list]]:
    """Every DAgger round's labelled episodes kept under ``out``, in round order, whatever
    student visited them: their labels are the expert's, so a new student may train on all of
    them. A round whose expert (the settings a label depends on) differs is refused."""
    from polish_dist.errors import PolishError

    prefix = "distill_dagger_" if label_seeds == 1 else "distill_denoised_dagger_"
    folders = sorted((p for p in out.glob(prefix + "*") if p.is_dir()
                      and p.name[len(prefix):].isdigit()), key=lambda p: int(p.name[len(prefix):]))
    wanted = json.loads(json.dumps(settings, default=float))
    if label_seeds > 1:
        wanted["denoised_labels"] = label_seeds
    found = []
    for folder in folders:
        made = folder / "settings.json"
        made = json.loads(made.read_text()) if made.is_file() else {}
        made = {k: v for k, v in made.items() if k not in _FITTING_KEYS}
        if not _same_settings(made, wanted):
            raise PolishError(f"{folder} holds labels of another expert: use another --out")
        eps = [_load_labelled(p) for p in sorted(folder.glob("*.npz"))]
        if eps:
            found.append((folder.name, eps))
    if not found:
        raise PolishError(f"--distill-from kept: no DAgger round's labels in {out} "
                          f"({prefix}<r>/); run --dagger-rounds there first")
    return found


def _distill(pool, settings: dict, out: Path, n_episodes, rounds, dagger_episodes,
             eval_episodes, epochs, learning_rates, display, label_seeds: int = 1,
             width: int | None = None, residuals: int = 0, kept: bool = False,
             weighting: dict | None = None, scaling: dict | None = None) -> dict:
    """The distillation ceiling; the expert's episodes and each DAgger round's labelled episodes
    are kept under ``out`` as they end (``distill_expert/``, ``distill_dagger_<r>/``), so a
    rerun with the same settings fits again without searching again. ``label_seeds`` > 1: the
    denoised episodes' labels instead of the expert's, DAgger's labels averaged as theirs.
    ``width``: the student's actor widened to that many units (``distillation.widen``); with
    ``residuals``, the width of each of that many residual members beside the frozen policy
    (``distillation.fit_residual``; default the policy's own). ``kept``: the denoised episodes
    and every DAgger round's labelled episodes already in ``out`` (whatever students visited
    them) are the training data, and no round is run. ``weighting`` ({"candidates": K, "clip":
    c}): each state's squared error weighted by its action spread over the training states'
    mean, capped at c (``distillation.loss_weights``), the spreads searched once with K
    candidates and kept beside each label file. ``scaling`` ({"scales": [...], "episodes": n}):
    each round's residual student with its correction times each scale
    (``distillation.scale_residuals``) over n selection episodes from resets of their own
    (``SCALE_SEEDS``); the best is the round's student, evaluated (and the unscaled one beside
    it, on the same resets) where the others are."""
    from polish_dist.algorithm.distillation import (Labelled, actor_widths, residual_width,
                                                    scale_residuals)

    policy = _WORKER["policy"]
    if residuals:
        width = width or actor_widths(policy)[0]  # (each member the actor's own width)
    # the evaluated student's actor width (a residual student's members sit beside the policy)
    shape = residual_width(policy, width, residuals) if residuals else width
    eval_from = EPISODE_SEEDS
    if label_seeds > 1:
        expert, rows = _denoised_labels(out, settings)
        n_episodes = len(expert)
        eval_from = max(r["seed"] for r in rows) + 1  # (never a reset it was trained on)
        base = float(np.mean([r["mean_action_return"] for r in rows]))
    else:
        expert = _resumable(pool, _expert_episode, out / "distill_expert",
                            [DISTILL_SEEDS + e for e in range(n_episodes)], settings, display,
                            LABELLED)
    expert_return = float(np.mean([e.episode_return for e in expert]))
    kept_rounds = _kept_rounds(out, settings, label_seeds) if kept else []
    held_out = expert[-1]
    train_parts = [*(expert[:-1] if n_episodes > 1 else expert),
                   *(e for _, eps in kept_rounds for e in eps)]
    spread_scale = float("nan")
    if weighting:  # (one pass over every file; the held-out one last unless it trains too)
        parts = train_parts + ([held_out] if n_episodes > 1 else [])
        spreads = _label_spreads(pool, parts, weighting["candidates"], display)
        spread_scale = float(np.mean(np.concatenate(spreads[:len(train_parts)])))
        parts = _weighted(parts, spreads, spread_scale, weighting["clip"])
        train_parts, held_out = parts[:len(train_parts)], parts[-1 if n_episodes > 1 else 0]
    train = Labelled.join(train_parts)
    display.line(f"[distillation] {n_episodes} expert episodes: return {expert_return:.1f}, "
                 f"{len(train)} training states ({len(kept_rounds)} kept DAgger rounds), "
                 f"{len(held_out)} held out")

    def episodes(weights, first_seed: int, n: int, student_width=None) -> list:
        return list(pool.map(_student_episode, [(weights, first_seed + e, 0, student_width)
                                                for e in range(n)]))

    def returns(weights, first_seed: int, n: int, student_width=None) -> np.ndarray:
        return np.array([e.episode_return for e in episodes(weights, first_seed, n,
                                                            student_width)])

    start_eps = episodes(policy.get_weights(), eval_from, eval_episodes)
    start_returns = np.array([e.episode_return for e in start_eps])
    start = float(start_returns.mean())
    if label_seeds == 1:
        # the mean action from the expert episodes' own resets: the gap the student may close
        base = float(returns(policy.get_weights(), DISTILL_SEEDS, n_episodes).mean())
    out_rows = {"expert": "denoised" if label_seeds > 1 else "expert",
                "label_seeds": label_seeds, "eval_seeds_from": eval_from,
                "expert_episodes": n_episodes, "expert_return": expert_return,
                "expert_mean_action_return": base, "start_return": start,
                "start_returns": start_returns.tolist(), **_endings(start_eps, "start"),
                "learning_rates": list(learning_rates), "student_width": width,
                "residuals": residuals, "epochs": epochs, "weighting": weighting,
                "spread_scale": spread_scale, "scaling": scaling,
                "kept_rounds": [{"folder": f, "episodes": len(eps), "states": sum(map(len, eps))}
                                for f, eps in kept_rounds], "rounds": []}
    # what a round's student (and so its labelled episodes) depends on; not on how many
    # episodes evaluate it
    fitting = {**settings, "epochs": epochs, "learning_rates": list(learning_rates),
               "expert_episodes": n_episodes}
    if label_seeds > 1:
        fitting["denoised_labels"] = label_seeds
    if width:
        fitting["student_width"] = width
    if residuals:
        fitting["residuals"] = residuals
    if weighting:
        fitting["weighting"] = weighting
    if scaling:  # (a DAgger round's states are the chosen student's)
        fitting["scaling"] = scaling
    for r in range(rounds + 1):
        fit, by_lr = _best_fit(policy, train, held_out, epochs, learning_rates, seed=r,
                               width=width, residuals=residuals)
        student, scaled = fit.student, {}
        if scaling:
            trials = [(a, returns(scale_residuals(fit.student, policy, a).get_weights(),
                                  SCALE_SEEDS, scaling["episodes"], shape))
                      for a in scaling["scales"]]
            chosen = max(trials, key=lambda t: (t[1].mean(), -t[0]))[0]  # (ties: the smaller)
            student = scale_residuals(fit.student, policy, chosen)
            scaled = {"scale": chosen, "selection": [{"scale": a, "return": float(t.mean()),
                                                      "returns": t.tolist()} for a, t in trials]}
            display.line(f"[distillation] round {r}: the correction scaled by "
                         + ", ".join(f"{a:g}: {t.mean():.1f}" for a, t in trials)
                         + f" over {scaling['episodes']} selection episodes; {chosen:g} kept")
        weights = student.get_weights()
        _save_student(student, out / f"student_{r}.zip")
        student_eps = episodes(weights, eval_from, eval_episodes, shape)
        student_returns = np.array([e.episode_return for e in student_eps])
        ret = float(student_returns.mean())
        # paired by reset: the student against the mean action on the same episodes
        gain, gain_ci = interval(student_returns - start_returns)
        if scaling:  # and against its own unscaled correction, on the same resets
            unscaled = (student_returns if scaled["scale"] == 1 else
                        returns(fit.student.get_weights(), eval_from, eval_episodes, shape))
            scaled.update(unscaled_return=float(unscaled.mean()),
                          unscaled_returns=unscaled.tolist())
            scaled["gain_over_unscaled"], scaled["gain_over_unscaled_ci"] = interval(
                student_returns - unscaled)
        out_rows["rounds"].append({**scaled,
            "round": r, "states": len(train), "epoch": fit.epoch,
            "learning_rate": fit.learning_rate, "train_error": fit.train_error,
            "held_out_error": fit.held_out_error,
            "plain_held_out_error": fit.plain_held_out_error,
            "start_held_out_error": fit.start_held_out_error,
            "lowest_train_error": fit.lowest_train_error, "curve": fit.curve,
            "by_learning_rate": by_lr, "student_return": ret,
            "student_returns": student_returns.tolist(), **_endings(student_eps, "student"),
            "gain": gain, "gain_ci": gain_ci})
        display.line(f"[distillation] round {r}: {len(train)} states, held-out error "
                     f"{fit.start_held_out_error:.3f} -> {fit.held_out_error:.3f} (epoch "
                     f"{fit.epoch}, learning rate {fit.learning_rate:g}; training error down to "
                     f"{fit.lowest_train_error:.3f}), student {ret:.1f} (start "
                     f"{start:.1f}, {gain:+.1f} ± {gain_ci:.1f}; expert {expert_return:.1f})")
        if r == rounds:
            break
        more = _dagger_round(pool, out, r, weights, dagger_episodes, fitting, display,
                             label_seeds, shape)
        if weighting:
            more = _weighted(more, _label_spreads(pool, more, weighting["candidates"], display),
                             spread_scale, weighting["clip"])
        train = Labelled.join([train, *more])
    # how far the last student goes from the mean action to the expert on the evaluation resets.
    # The expert is not run there (each of its steps costs K x h): its return on its own resets
    # stands for its level. A ratio of two gains, each over the mean action on its own resets,
    # would carry the luck of the expert's few resets into the share (walking Ant: the mean
    # action made 4690 on the expert's 10 and 3669 on the 200 evaluation ones, 66% against 50%).
    # Undefined where the expert is no better than the start.
    last = out_rows["rounds"][-1]
    span = expert_return - start
    out_rows["share_of_gap"] = (float((last["student_return"] - start) / span) if span > 0
                                else float("nan"))
    halfway = (start_returns + expert_return) / 2  # per reset: the bar the issue sets
    out_rows["against_halfway"], out_rows["against_halfway_ci"] = interval(
        np.asarray(last["student_returns"]) - halfway)
    return out_rows


def _endings(eps: list, who: str) -> dict:
    """How the evaluation episodes ended: how many the env terminated before T, and the return
    per step of the others (a student may walk faster and fall as often: the two parts of a
    return that a mean hides)."""
    up = [e for e in eps if not e.terminated]
    return {f"{who}_terminated": sum(e.terminated for e in eps),
            f"{who}_lengths": [e.length for e in eps],
            f"{who}_return_per_step_up": float(np.mean([e.episode_return / e.length for e in up]))
            if up else float("nan")}


def _save_student(student, path: Path) -> None:
    """Round r's student as an SB3 PPO .zip (and its VecNormalize statistics), written beside
    and then renamed: ``polish-dist eval`` and ``run --init`` open it."""
    from polish_dist.algorithm.policy import vecnormalize_path

    tmp = student.save_sb3(path.with_name(path.stem + ".tmp.zip"))
    if vecnormalize_path(tmp).is_file():
        vecnormalize_path(tmp).rename(vecnormalize_path(path))
    tmp.rename(path)


def _dagger_round(pool, out: Path, r: int, weights, episodes: int, fitting: dict,
                  display, label_seeds: int = 1, width: int | None = None) -> list:
    """Round ``r``'s student episodes, each state labelled by the expert (averaged over
    ``label_seeds`` seeds); kept as they end. (The student is the fit of the rounds before,
    itself fixed by ``fitting``.)"""
    folder = f"distill_dagger_{r}" if label_seeds == 1 else f"distill_denoised_dagger_{r}"
    return _resumable(pool, _student_episode, out / folder,
                      [(weights, DAGGER_SEEDS + 100 * r + e, label_seeds, width)
                       for e in range(episodes)],
                      fitting, display, LABELLED, name=lambda item: str(item[1]))


def _best_fit(policy, train, held_out, epochs: int, learning_rates, seed: int,
              width: int | None = None, residuals: int = 0):
    """The student fitted at each learning rate; the one with the lowest held-out error is
    kept (a rate too large for a converged policy moves it further than the target asks in
    one epoch, and the policy itself, epoch 0, then wins). ``residuals`` > 0: that many
    residual members of ``width`` units beside the frozen policy instead."""
    from polish_dist.algorithm.distillation import fit_residual, fit_student

    if residuals:
        fits = [fit_residual(policy, train, held_out, epochs=epochs, learning_rate=lr,
                             seed=seed, width=width, members=residuals)
                for lr in learning_rates]
    else:
        fits = [fit_student(policy, train, held_out, epochs=epochs, learning_rate=lr,
                            seed=seed, width=width) for lr in learning_rates]
    by_lr = [{"learning_rate": f.learning_rate, "held_out_error": f.held_out_error,
              "epoch": f.epoch, "lowest_train_error": f.lowest_train_error} for f in fits]
    return min(fits, key=lambda f: f.held_out_error), by_lr


def format_learnability(s: dict) -> str:
    from polish_dist.studies.bench_expert import describe_search

    lines = [f"{s['env']} (T = {s['T']}), policy {s['init']}; expert "
             f"{describe_search({**s['search'], 'guard': 'none'})} (one step at a time, no "
             f"guard); target {s['target']['weights']} / "
             f"{s['target']['form']}"]
    if s.get("perturb"):
        lines[0] += (f"; the denoised expert and the distillation's labels searched from copies "
                     f"of each state, N(0, {s['perturb']:g}^2) on qpos and qvel")
    if "shares" in s:
        g = s["shares"]
        lines += ["", "| states x seeds | qpos / qvel noise per seed | systematic share: taken / target | deviation RMS "
                  "(policy stds): taken / target | seed-averaged RMS: taken / target | sim steps "
                  "per call |", "| ---: | ---: | ---: | ---: | ---: | ---: |",
                  f"| {g['states']} x {g['seeds']} | {g.get('perturb', 0):g} | {g['taken']:.2f} / {g['target']:.2f} | "
                  f"{g['taken_rms']:.3f} / {g['target_rms']:.3f} | {g['taken_mean_rms']:.3f} / "
                  f"{g['target_mean_rms']:.3f} | {g['env_steps_per_call']:.0f} |"]
    if "denoised" in s:
        g = s["denoised"]
        lines += ["", "| whole episodes | mean action | denoised expert | difference (95% CI) | "
                  "gain | ahead / behind |", "| ---: | ---: | ---: | ---: | ---: | ---: |",
                  f"| {g['n']} | {g['a']:.1f} | {g['b']:.1f} | {g['diff']:+.1f} ± "
                  f"{g['diff_ci']:.1f} | {g['gain_pct']:+.1f}% | {g['ahead']} / {g['behind']} |"]
    if "rescue" in s:
        g = s["rescue"]
        lines += ["", f"Rescue ({g['actor']}): from {g['notice']} steps before each early end "
                  f"(the env's termination before T) of its episodes, the expert acts for "
                  f"{g['notice'] + g['hold']} steps and then the actor for {g['after']}; the "
                  f"control is the actor alone for as long from a copy of the state with "
                  f"N(0, {g['control_scale']:g}^2) on qpos and qvel.", "",
                  "| episodes | early ends (median step) | kept up by the expert | by the "
                  "control | only the expert / only the control | McNemar p |",
                  "| ---: | ---: | ---: | ---: | ---: | ---: |",
                  f"| {g['episodes']} | {g['ends']} ({g['median_end']:.0f}) | "
                  f"{g['expert_kept_up']} | {g['control_kept_up']} | {g['expert_only']} / "
                  f"{g['control_only']} | {g['p']:.3g} |"]
    if "distillation" in s:
        g = s["distillation"]
        if np.isfinite(g["share_of_gap"]):
            gap = (f"the last round's student goes {100 * g['share_of_gap']:.0f}% of the way "
                   "from the mean action to the expert on the evaluation resets (the expert's "
                   "return from its own resets as its level)")
            if "against_halfway" in g:  # (reports written before it have no such figure)
                gap += (f", {g['against_halfway']:+.1f} ± {g['against_halfway_ci']:.1f} "
                        "against the halfway point on the same resets")
        else:
            gap = "the expert is no better than the mean action there"
        if g.get("residuals"):
            gap += (f" (the student: {g['residuals']} residual networks of "
                    f"{g['student_width']} units beside the frozen policy, averaged)")
        elif g.get("student_width"):
            gap += f" (the student's actor widened to {g['student_width']} units)"
        if g.get("kept_rounds"):
            gap += (f"; trained on the kept labels of {len(g['kept_rounds'])} DAgger rounds as "
                    f"well ({sum(k['states'] for k in g['kept_rounds'])} states)")
        if g.get("weighting"):
            w = g["weighting"]
            gap += (f"; each state's error weighted by its action spread (the std of "
                    f"{w['candidates']} candidates' Q) over the training states' mean "
                    f"({g['spread_scale']:.4g}), capped at {w['clip']:g}: the held-out errors "
                    "are weighted (unweighted after: "
                    + ", ".join(f"{r['plain_held_out_error']:.3f}" for r in g["rounds"]) + ")")
        source = ("denoised expert episodes (labels averaged over "
                  f"{g['label_seeds']} seeds)" if g.get("expert") == "denoised" else
                  "expert episodes")
        lines += ["", f"Distillation: {g['expert_episodes']} {source}, return "
                  f"{g['expert_return']:.1f} (the mean action from the same resets "
                  f"{g['expert_mean_action_return']:.1f}); the mean action on the evaluation "
                  f"resets {g['start_return']:.1f}; {gap}.",
                  "", "| round | states | held-out error (policy stds): before / after | kept "
                  "epoch | learning rate | lowest training error | student return | against "
                  "the mean action, same resets (95% CI) | terminated before T: student / "
                  "mean action | return per step of the others: student / mean action |",
                  "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        for r in g["rounds"]:
            paired = (f"{r['gain']:+.1f} ± {r['gain_ci']:.1f}" if "gain" in r else "")
            lines.append(f"| {r['round']} | {r['states']} | {r['start_held_out_error']:.3f} / "
                         f"{r['held_out_error']:.3f} | {r['epoch']} | "
                         f"{r.get('learning_rate', 1e-3):g} | "
                         f"{r.get('lowest_train_error', float('nan')):.3f} | "
                         f"{r['student_return']:.1f} | {paired} | "
                         f"{_pair(r, g, 'terminated', 'd')} | "
                         f"{_pair(r, g, 'return_per_step_up', '.3f')} |")
        scaled = [r for r in g["rounds"] if "scale" in r]
        if scaled:
            lines += ["", f"Each round's residual correction scaled, over "
                      f"{g['scaling']['episodes']} selection episodes (resets "
                      f"{SCALE_SEEDS}+); the best is the student above, beside its unscaled "
                      "self on the evaluation resets:", "",
                      "| round | " + " | ".join(f"x{a:g}" for a in g["scaling"]["scales"])
                      + " | kept | unscaled student | kept against unscaled (95% CI) |",
                      "| ---: |" + " ---: |" * (len(g["scaling"]["scales"]) + 3)]
            for r in scaled:
                lines.append(f"| {r['round']} | " + " | ".join(f"{t['return']:.1f}"
                                                             for t in r["selection"])
                             + f" | x{r['scale']:g} | {r['unscaled_return']:.1f} | "
                             f"{r['gain_over_unscaled']:+.1f} ± "
                             f"{r['gain_over_unscaled_ci']:.1f} |")
    return "\n".join(lines) + "\n"


def _pair(row: dict, g: dict, key: str, fmt: str) -> str:
    """A student's figure beside the mean action's on the same resets (blank in reports made
    before they were kept)."""
    if f"student_{key}" not in row:
        return ""
    return f"{format(row[f'student_{key}'], fmt)} / {format(g[f'start_{key}'], fmt)}"


def learnability_table(summaries: list[dict]) -> str:
    """One row per measured setting (``learnability.json`` files): what ``bench expert --table``
    prints for directories that hold one."""
    from polish_dist.studies.bench_expert import describe_search

    lines = ["| policy | expert (one step, no guard) | target: form, temperature | states x seeds | "
             "qpos / qvel noise | systematic share: taken / target | target RMS (stds) | "
             "its systematic RMS | sim steps per call | denoised expert against the mean "
             "action (95% CI) |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for s in summaries:
        g = s.get("shares")
        row = [Path(s["init"]).parent.name, describe_search({**s["search"], "guard": "none"}),
               f"{s['target']['form']}, {s['target']['temperature']:g}"]
        if g:
            systematic = np.sqrt(max(g["target"], 0.0)) * g["target_rms"]
            row += [f"{g['states']} x {g['seeds']}", f"{g.get('perturb', 0):g}",
                    f"{g['taken']:.2f} / {g['target']:.2f}", f"{g['target_rms']:.3f}",
                    f"{systematic:.3f}", f"{g['env_steps_per_call']:.0f}"]
        else:
            row += ["", f"{s['perturb']:g}" if s.get("perturb") else ""] + [""] * 4
        d = s.get("denoised")
        row.append(f"{d['b']:.0f} vs {d['a']:.0f} ({d['diff']:+.0f} ± {d['diff_ci']:.0f}, "
                   f"{d['n']} episodes)" if d else "")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"
