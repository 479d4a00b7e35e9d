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

Plain Python, one process, no Ray.
"""

from __future__ import annotations

import dataclasses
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


def iteration_data(config: Config, env, np_policy, draw: int):
    """One iteration's search data from ``np_policy``, seeded as run iteration ``draw``."""
    from polish_dist.algorithm.learning.learner import search_dataset
    from polish_dist.reference import iteration_segments

    _, segments = iteration_segments(config, env, np_policy, draw)
    return (search_dataset(config.train, config.search.discount, segments, env.action_space),
            segments)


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
               draws: int = 3, noise_draws: int = 2, episodes: int = 30, log=print) -> dict:
    """Run the study; writes step.json, step.md and step.csv into ``out``."""
    from polish_dist.algorithm.envs import make_env
    from polish_dist.algorithm.learning.learner import noise_targets, target_shift
    from polish_dist.algorithm.learning.update import PolicyUpdate
    from polish_dist.algorithm.policy import Policy
    from polish_dist.algorithm.rollout import episode_returns
    from polish_dist.runtime import one_torch_thread

    one_torch_thread()
    c = config
    epochs = list(epochs or [c.train.epochs])
    out.mkdir(parents=True, exist_ok=True)
    env = make_env(c.env)
    policy = Policy.load_sb3(init, c.policy.vecnormalize, env_id=env.env_id)
    policy.check_fits(env.obs_dim, env.act_dim, env.env_id)
    start = policy.get_weights()
    base_policy = policy.numpy()
    began = time.perf_counter()
    base = np.asarray(episode_returns(env, base_policy, episodes, EVAL_SEEDS, True))
    log(f"untrained: {base.mean():.1f} ± {base.std():.1f} over {episodes} episodes")

    def train_and_eval(data, n_epochs: int) -> tuple[np.ndarray, float]:
        policy.set_weights(start)
        update = PolicyUpdate(policy, dataclasses.replace(c.train, epochs=n_epochs),
                              seed=derive_seed(c.run.seed, "train"))
        stats = update.train(data)
        returns = np.asarray(episode_returns(env, policy.numpy(), episodes, EVAL_SEEDS, True))
        return returns, float(stats["mean_shift_std"])

    rows = []
    for draw in range(1, draws + 1):
        t0 = time.perf_counter()
        data, segments = iteration_data(c, env, base_policy, draw)
        shift = target_shift(data)
        log(f"draw {draw}: {len(data)} rows from {len(segments)} segments, search shift "
            f"{shift:.3f} stds ({time.perf_counter() - t0:.0f}s)")
        for n_epochs, scale in itertools.product(epochs, scales):
            jobs = [("search", 0, scaled_targets(data, scale)),
                    ("flip", 0, scaled_targets(data, -scale))]
            for d in range(noise_draws):
                rng = np.random.default_rng(derive_seed(c.run.seed, "step-noise", draw, d,
                                                        int(round(scale * 1000))))
                jobs.append(("noise", d, noise_targets(data, scale * shift, rng)))
            for kind, d, targets in jobs:
                returns, moved = train_and_eval(targets, n_epochs)
                rows.append({"draw": draw, "kind": kind, "noise_draw": d, "epochs": n_epochs,
                             "scale": scale, "shift": target_shift(targets), "moved": moved,
                             "return_mean": float(returns.mean()), "diffs": returns - base})
                log(f"  {n_epochs} epochs, {kind} x{scale:g}: shift {rows[-1]['shift']:.3f}, "
                    f"moved {moved:.3f}, return {returns.mean():.1f} "
                    f"({(returns - base).mean():+.1f})")
    policy.set_weights(start)
    summary = summarise(rows)
    text = table(summary, float(base.mean()))
    result = {"env": c.env.id, "init": str(init), "episodes": episodes, "draws": draws,
              "noise_draws": noise_draws, "scales": list(scales), "epochs": epochs,
              "base_mean": float(base.mean()), "base_returns": base.tolist(),
              "seconds": time.perf_counter() - began, "summary": summary,
              "rows": [{**r, "diffs": np.asarray(r["diffs"]).tolist()} for r in rows],
              "config": c.to_dict()}
    (out / "step.json").write_text(json.dumps(result, indent=1))
    (out / "step.md").write_text(f"# Step size: {c.env.id} from {init}\n\n{text}")
    write_csv(out / "step.csv", [{k: v for k, v in r.items() if k != "diffs"} for r in rows])
    result["table"] = text
    return result
