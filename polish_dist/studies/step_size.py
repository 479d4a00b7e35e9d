"""``polish-dist bench step``: is the search's update a direction that improves the policy, and
at what step size does it beat noise of the same size?

Under a held-out check, any small step looks like an improvement now and then (the noise
control of Figure 2 shows it). What separates a real improvement direction from noise is how
the return responds as the step grows: along a real direction it rises before it falls, along
a random one it only falls. This study measures that response from one policy, without the
validation that would hide it:

1. ``draws`` independent iterations of POLISH's data from the same policy (``algo.rollouts``
   rollouts each, the search from every t-th start, seeded as run iteration 1, 2, ...).
2. For each draw, each number of epochs and each scale c, the policy, from the same weights
   and a fresh optimizer (a run's first update), trained on
   - ``search``: the search's targets with their shift scaled by c
     (mean + c * (target - mean); c = 1 is what a run trains on), and
   - ``flip``: the same per-state offsets negated (mean - c * (target - mean)): a target of
     the same size and structure in the opposite direction, so what it does is what the
     search's direction is worth beyond a move of that shape, and
   - ``noise``: the mean plus Gaussian noise of c times the search's RMS shift, in policy
     stds (Figure 2's noise control at c = 1), ``noise_draws`` draws.
3. Each trained policy's mean action over the same ``episodes`` evaluation episodes (reset
   seeds 5000000 + i, which nothing else uses), paired against the untrained policy's.

Two learners take the same targets (``learner``):

- ``policy``: the run's own update (``PolicyUpdate``: the policy's weights, ``train.*``,
  ``epochs`` epochs), which moves the converged function everywhere at once;
- ``residual``: the policy frozen and a correction beside it (``distillation.fit_residual``:
  ``members`` networks regressed onto the targets' offsets, up to ``epochs`` epochs, the epoch
  with the lowest error on held-out segments kept), optionally each row's error weighted by
  how much the action matters there (``weigh_by="spread"``: the std of the root candidates' Q).
  This is the student that took the expert's gain over whole episodes in ``bench expert``.

Each draw's rows are kept in ``out/draws/`` with the settings that made them, so a study of
the other learner, or one cut off, reads them back instead of searching again.

Plain Python, one process, no Ray.
"""

from __future__ import annotations

import dataclasses
import io
import itertools
import json
import time
from pathlib import Path

import numpy as np

from polish_dist.algorithm.learning.learner import scaled_targets
from polish_dist.algorithm.validation import mean_and_standard_error
from polish_dist.config import Config
from polish_dist.seeds import derive_seed
from polish_dist.studies.tables import write_csv

EVAL_SEEDS = 5_000_000
KINDS = ("search", "flip", "noise")
LEARNERS = ("policy", "residual")


def iteration_data(config: Config, env, np_policy, draw: int):
    """One iteration's search data from ``np_policy``, seeded as run iteration ``draw``."""
    from polish_dist.algorithm.learning.learner import search_dataset
    from polish_dist.reference import iteration_segments

    _, segments = iteration_segments(config, env, np_policy, draw)
    return (search_dataset(config.train, config.search.discount, segments, env.action_space),
            segments)


def draw_key(config: Config, init: str) -> dict:
    """What a draw's rows depend on: a cached draw made under other settings is refused."""
    c = config
    return {"env": dataclasses.asdict(c.env), "init": str(init),
            "search": dataclasses.asdict(c.search), "segment_length": c.algo.segment_length,
            "rollouts": c.algo.rollouts, "seed": c.run.seed,
            "target": dataclasses.asdict(c.train.target_spec()),
            "segment_filter": c.train.segment_filter, "gae_lambda": c.train.gae_lambda}


def draw_rows(config: Config, env, np_policy, draw: int, init: str, cache: Path):
    """Draw ``draw``'s rows, each row's action spread (the std of its root candidates' Q) and
    its segment's index: read from ``cache`` when a study with the same settings wrote them,
    else searched and written there. Returns (dataset, spread, segment, seconds searched)."""
    from polish_dist.algorithm.learning.dataset import FIELDS, Dataset
    from polish_dist.checkpoint import atomic_write
    from polish_dist.errors import PolishError

    key = json.dumps(draw_key(config, init), sort_keys=True, default=str)
    path = cache / f"draw_{draw}.npz"
    if path.is_file():
        z = np.load(path)
        if str(z["key"]) != key:
            raise PolishError(f"bench step: {path} was searched under other settings (env, init, "
                              "search, segments or target); use another --out")
        return (Dataset.from_dict({f: z[f] for f in FIELDS}), z["spread"], z["segment"],
                float(z["seconds"]))
    from polish_dist.algorithm.learning.residual_learner import segment_rows

    t0 = time.perf_counter()
    data, segments = iteration_data(config, env, np_policy, draw)
    spread, segment = segment_rows(segments)
    seconds = time.perf_counter() - t0
    buffer = io.BytesIO()
    np.savez(buffer, key=np.asarray(key), spread=spread, segment=segment,
             seconds=np.asarray(seconds), **data.to_dict())
    cache.mkdir(parents=True, exist_ok=True)
    atomic_write(path, buffer.getvalue())
    return data, spread, segment, seconds


def fit_residual_update(policy, data, spread: np.ndarray, segment: np.ndarray, epochs: int,
                        members: int, learning_rate: float, weigh_by: str, weight_clip: float,
                        seed: int):
    """The residual learner on one draw's targets (``residual_learner.fit_correction``, the
    run's own fit): the policy frozen, ``members`` networks regressed onto the targets'
    offsets, the best epoch on the held-out segments kept. Returns the ``distillation.Fit``."""
    from polish_dist.algorithm.learning.residual_learner import fit_correction

    # the target as an offset from the policy's mean (what the run's update applies)
    targets = policy.numpy().mean(data.obs) + (data.target_mean - data.search_mean)
    return fit_correction(policy, data.obs, targets, spread, segment, epochs, members,
                          weigh_by, seed, learning_rate, weight_clip)


def summarise(rows: list[dict]) -> list[dict]:
    """One line per (epochs, scale, kind): the paired difference to the untrained policy pooled
    over draws (and noise draws), per-draw means, and how far the policy moved."""
    out = []
    keys = sorted({(r["epochs"], r["scale"], r["kind"]) for r in rows},
                  key=lambda k: (k[0], k[1], KINDS.index(k[2])))
    for epochs, scale, kind in keys:
        sel = [r for r in rows
               if r["kind"] == kind and r["scale"] == scale and r["epochs"] == epochs]
        diffs = np.concatenate([r["diffs"] for r in sel])
        mean, se = mean_and_standard_error(diffs)
        per_draw = [float(np.mean(np.concatenate([r["diffs"] for r in sel if r["draw"] == d])))
                    for d in sorted({r["draw"] for r in sel})]
        out.append({"kind": kind, "epochs": epochs, "scale": scale, "runs": len(sel),
                    "episodes": len(diffs), "diff_mean": mean, "diff_se": se,
                    "draw_means": per_draw,
                    "return_mean": float(np.mean([r["return_mean"] for r in sel])),
                    "shift": float(np.mean([r["shift"] for r in sel])),
                    "moved": float(np.mean([r["moved"] for r in sel]))})
    return out


def table(summary: list[dict], base: float) -> str:
    lines = [f"untrained policy: {base:.1f} (mean action)", "",
             "| epochs | scale | targets | target shift (stds) | policy moved (stds) | return | "
             "vs untrained (± SE) | per data draw |",
             "| ---: | ---: | --- | ---: | ---: | ---: | ---: | --- |"]
    for s in summary:
        draws = ", ".join(f"{d:+.1f}" for d in s["draw_means"])
        lines.append(f"| {s['epochs']} | {s['scale']:g} | {s['kind']} | {s['shift']:.3f} | "
                     f"{s['moved']:.3f} | {s['return_mean']:.1f} | "
                     f"{s['diff_mean']:+.1f} ± {s['diff_se']:.1f} | {draws} |")
    return "\n".join(lines) + "\n"


def step_study(config: Config, init: str, out: Path, scales=(0.5, 1, 2, 4), epochs=None,
               draws: int = 3, noise_draws: int = 2, episodes: int = 30, learner: str = "policy",
               members: int = 5, learning_rate: float = 1e-3, weigh_by: str = "none",
               weight_clip: float = 5.0, pool: bool = False, log=print) -> dict:
    """Run the study; writes step.json, step.md and step.csv into ``out`` (and each trained
    policy's row to ``out/rows.jsonl`` as it finishes, which a rerun with the same settings
    reads back). ``epochs``: the policy learner's epochs, or the residual's most (default
    ``train.epochs``, and 200 for the residual). ``pool``: train once on every draw's rows
    together (the data a run aggregating ``draws`` iterations of this policy would hold)
    rather than on each draw apart."""
    from polish_dist.algorithm.envs import make_env
    from polish_dist.algorithm.learning.learner import noise_targets, target_shift
    from polish_dist.algorithm.learning.update import PolicyUpdate
    from polish_dist.algorithm.policy import Policy
    from polish_dist.algorithm.rollout import episode_returns
    from polish_dist.runtime import one_torch_thread

    if learner not in LEARNERS:
        raise ValueError(f"learner {learner!r}: must be one of {LEARNERS}")
    one_torch_thread()
    c = config
    epochs = list(epochs or [c.train.epochs if learner == "policy" else 200])
    out.mkdir(parents=True, exist_ok=True)
    env = make_env(c.env)
    policy = Policy.load_sb3(init, c.policy.vecnormalize, env_id=env.env_id)
    policy.check_fits(env.obs_dim, env.act_dim, env.env_id)
    start = policy.get_weights()
    base_policy = policy.numpy()
    began = time.perf_counter()
    base = np.asarray(episode_returns(env, base_policy, episodes, EVAL_SEEDS, True))
    log(f"untrained: {base.mean():.1f} ± {base.std():.1f} over {episodes} episodes")
    settings = {"learner": learner, "episodes": episodes, "train": c.train.to_dict(),
                "pooled_draws": draws if pool else None}
    if learner == "residual":
        settings.update(members=members, learning_rate=learning_rate, weigh_by=weigh_by,
                        weight_clip=weight_clip)
    fingerprint = json.dumps(settings, sort_keys=True)
    done = _finished_rows(out / "rows.jsonl", fingerprint)

    def train_and_eval(data, n_epochs: int, spread, segment) -> tuple[np.ndarray, float, dict]:
        policy.set_weights(start)
        if learner == "policy":
            update = PolicyUpdate(policy, dataclasses.replace(c.train, epochs=n_epochs),
                                  seed=derive_seed(c.run.seed, "train"))
            stats = update.train(data)
            trained, moved, extra = policy.numpy(), float(stats["mean_shift_std"]), {}
        else:
            fit = fit_residual_update(policy, data, spread, segment, n_epochs, members,
                                      learning_rate, weigh_by, weight_clip,
                                      derive_seed(c.run.seed, "residual"))
            trained = fit.student.numpy()
            moved = float(np.mean(np.abs(trained.mean(data.obs) - base_policy.mean(data.obs))
                                  / base_policy.std))
            extra = {"best_epoch": fit.epoch, "held_out_start": fit.start_held_out_error,
                     "held_out_best": fit.held_out_error}
        returns = np.asarray(episode_returns(env, trained, episodes, EVAL_SEEDS, True))
        return returns, moved, extra

    def each_draw():
        for draw in range(1, draws + 1):
            data, spread, segment, seconds = draw_rows(c, env, base_policy, draw, init,
                                                       out / "draws")
            log(f"draw {draw}: {len(data)} rows from {int(segment.max()) + 1} segments, "
                f"search shift {target_shift(data):.3f} stds (searched in {seconds:.0f}s)")
            yield draw, data, spread, segment

    if pool:  # one training set of every draw's rows (0 in the rows' "draw")
        parts = list(each_draw())
        data = parts[0][1]
        for p in parts[1:]:
            data = data.concat(p[1])
        offsets = np.cumsum([0] + [int(p[3].max()) + 1 for p in parts[:-1]])
        batches = [(0, data, np.concatenate([p[2] for p in parts]),
                    np.concatenate([p[3] + o for p, o in zip(parts, offsets)]))]
        log(f"pooled: {len(data)} rows from {len(parts)} draws")
    else:
        batches = each_draw()
    rows = []
    for draw, data, spread, segment in batches:
        shift = target_shift(data)
        for n_epochs, scale in itertools.product(epochs, scales):
            jobs = [("search", 0, lambda: scaled_targets(data, scale)),
                    ("flip", 0, lambda: scaled_targets(data, -scale))]
            for d in range(noise_draws):
                def noisy(d=d):
                    rng = np.random.default_rng(derive_seed(c.run.seed, "step-noise", draw, d,
                                                            int(round(scale * 1000))))
                    return noise_targets(data, scale * shift, rng)
                jobs.append(("noise", d, noisy))
            for kind, d, make in jobs:
                key = (draw, kind, d, n_epochs, scale)
                if key in done:
                    rows.append(done[key])
                    continue
                targets = make()
                returns, moved, extra = train_and_eval(targets, n_epochs, spread, segment)
                row = {"draw": draw, "kind": kind, "noise_draw": d, "epochs": n_epochs,
                       "scale": scale, "shift": target_shift(targets), "moved": moved,
                       "return_mean": float(returns.mean()), "diffs": returns - base, **extra}
                rows.append(row)
                _append_row(out / "rows.jsonl", fingerprint, row)
                log(f"  {n_epochs} epochs, {kind} x{scale:g}: shift {row['shift']:.3f}, "
                    f"moved {moved:.3f}, return {returns.mean():.1f} "
                    f"({(returns - base).mean():+.1f})")
    policy.set_weights(start)
    summary = summarise(rows)
    text = table(summary, float(base.mean()))
    result = {"env": c.env.id, "init": str(init), "episodes": episodes, "draws": draws,
              "noise_draws": noise_draws, "scales": list(scales), "epochs": epochs,
              "learner": settings, "pooled": pool, "base_mean": float(base.mean()),
              "base_returns": base.tolist(), "seconds": time.perf_counter() - began,
              "summary": summary,
              "rows": [{**r, "diffs": np.asarray(r["diffs"]).tolist()} for r in rows],
              "config": c.to_dict()}
    (out / "step.json").write_text(json.dumps(result, indent=1))
    (out / "step.md").write_text(f"# Step size: {c.env.id} from {init}, learner {learner}\n\n"
                                 f"{text}")
    write_csv(out / "step.csv", [{k: v for k, v in r.items() if k != "diffs"} for r in rows])
    result["table"] = text
    return result


def _finished_rows(path: Path, fingerprint: str) -> dict:
    """Rows a study with the same learner settings finished, by (draw, kind, noise draw,
    epochs, scale)."""
    done = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            if not line.strip():
                continue
            r = json.loads(line)
            if r.pop("settings") == fingerprint:
                r["diffs"] = np.asarray(r["diffs"])
                done[(r["draw"], r["kind"], r["noise_draw"], r["epochs"], r["scale"])] = r
    return done


def _append_row(path: Path, fingerprint: str, row: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps({**row, "diffs": np.asarray(row["diffs"]).tolist(),
                            "settings": fingerprint}) + "\n")
