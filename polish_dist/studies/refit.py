"""``polish-dist bench refit``: how much of the residual learner's update is its own fit.

The residual learner (``train.learner: residual``) refits its correction from zero on every
iteration's rows (a rejected one's stay) each iteration, and the validation gate then judges
that candidate. Two fits of the same rows differ by their members' initial weights and
batches, and each candidate carries a fresh draw of that difference. This study takes a
run's checkpoint, refits its rows exactly as the learner would at the next iteration, once
per seed, and reports:

- each fit's move from the policy in use (mean |mean difference| / the policy's std, the
  learner's ``train/mean_shift_std``), on all rows and on the newest iteration's;
- how far apart the fits are on the same states (two seeds' distance): if the draws are
  independent, a fit's own share of its move is about that distance / sqrt(2);
- each fit's held-out error curve, and where it bottoms out against ``train.residual_epochs``
  when ``epochs`` is larger (does the cap bind?).

``members`` asks whether more members would cut that draw: their average is the correction,
so if each member's own error were independent, the fits' distance would fall as
1/sqrt(members). (Measured on Walker2d: 0.074, 0.064 and 0.042 apart at 5, 10 and 20
members, each fit's move from the policy in use unchanged.)

``warm_start`` asks what a refit from the kept correction instead of from zero would do: the
fits then share their start and differ only by their batches. (Measured on Walker2d: it keeps
epoch 0, since the kept fit was chosen on the same held-out segments, so it is no option of
the learner's.)

A fit is a function of its seed: two fits with the same seed are identical, which the test
checks as the control. Plain Python, one process, no Ray.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from polish_dist.errors import PolishError


def _distance(a: np.ndarray, b: np.ndarray, std: np.ndarray) -> float:
    return float(np.mean(np.abs(a - b) / std))


def refit_study(checkpoint: str | Path, seeds: list[int], epochs: int | None = None,
                out: str | Path | None = None, warm_start: bool = False,
                members: int | None = None) -> dict:
    """Refit ``checkpoint``'s residual rows once per seed in ``seeds`` for ``epochs`` epochs
    (default: the run's ``train.residual_epochs``) with ``members`` members (default: the run's
    ``train.residual_members``), each from zero as the learner fits, or with
    ``warm_start`` from the policy in use's correction; the result as a dict, also written to
    ``out/refit.json`` when ``out`` is given."""
    from polish_dist.algorithm.envs import make_env
    from polish_dist.algorithm.learning.make import make_learner
    from polish_dist.algorithm.learning.residual_learner import (ResidualLearner,
                                                                 fit_correction)
    from polish_dist.api import resolve_checkpoint
    from polish_dist.config import from_dict
    from polish_dist.run_dir import checkpoint_state

    # Checked here, not only in the command, so that the Python API refuses the same values
    # (a 0 would otherwise fall back to the run's count like a missing one).
    if len(set(seeds)) < 2:
        raise PolishError(f"bench refit: --seeds {' '.join(map(str, seeds))}: give at least "
                          "two different seeds (their fits' distance is the measure)")
    for name, value in (("epochs", epochs), ("members", members)):
        if value is not None and value < 1:
            raise PolishError(f"bench refit: --{name} {value}: must be >= 1")
    ckpt = resolve_checkpoint(checkpoint)
    files, state = checkpoint_state(ckpt)
    config = from_dict(state["config"])
    if config.train.learner != "residual":
        raise PolishError(f"bench refit: {ckpt} is a run of train.learner = "
                          f"{config.train.learner!r}; only the residual learner refits")
    s = config.train
    epochs = epochs or s.residual_epochs
    members = members or s.residual_members
    if warm_start and members != s.residual_members:  # (refused before the learner loads)
        raise PolishError(f"bench refit: {members} members with a warm start: the kept "
                          f"correction has the run's {s.residual_members}")
    learner = make_learner(config, make_env(config.env), files)
    assert isinstance(learner, ResidualLearner)
    obs, targets, spread, segment = learner.rows()
    newest = learner.parts[-1][1].obs
    current = learner.policy.numpy()
    std = current.std
    start = learner.kept_members() if warm_start else None
    began = time.perf_counter()
    fits = []
    for seed in seeds:
        t = time.perf_counter()
        fit = fit_correction(learner.base, obs, targets, spread, segment, epochs,
                             members, s.weigh_by, seed, start=start)
        held = [h for _, h in fit.curve]
        cap = min(s.residual_epochs, len(held) - 1)
        fits.append((fit.student.numpy(), {
            "seed": seed, "kept_epoch": fit.epoch, "held_out_error": fit.held_out_error,
            "start_held_out_error": fit.start_held_out_error,
            "best_within_cap": {"epoch": int(np.argmin(held[:cap + 1])),
                                "held_out_error": float(min(held[:cap + 1]))},
            "held_out_curve": held, "seconds": time.perf_counter() - t}))
    report = {"checkpoint": str(ckpt), "rows": len(obs), "newest_rows": len(newest),
              "iterations": [p[0] for p in learner.parts], "epochs": epochs,
              "residual_epochs": s.residual_epochs, "members": members,
              "run_members": s.residual_members,
              "weigh_by": s.weigh_by, "warm_start": bool(warm_start),
              "fits": [f for _, f in fits], "move": [], "apart": []}
    for where, x in (("all rows", obs), ("newest iteration's rows", newest)):
        means = [student.mean(x) for student, _ in fits]
        report["move"].append({"rows": where, "from_policy_in_use": [
            _distance(m, current.mean(x), std) for m in means]})
        report["apart"].append({"rows": where, "pairs": [
            {"seeds": [seeds[i], seeds[j]], "distance": _distance(means[i], means[j], std)}
            for i in range(len(means)) for j in range(i + 1, len(means))]})
    report["seconds"] = time.perf_counter() - began
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / "refit.json").write_text(json.dumps(report, indent=1))
    return report


def format_report(r: dict) -> list[str]:
    lines = [f"{r['checkpoint']}: {r['rows']} rows from iterations {r['iterations'][0]}-"
             f"{r['iterations'][-1]} ({r['newest_rows']} the newest), {r['members']} members, "
             f"weigh_by {r['weigh_by']}, up to {r['epochs']} epochs, "
             + ("from the policy in use's correction" if r["warm_start"] else "from zero")]
    for f in r["fits"]:
        b = f["best_within_cap"]
        lines.append(f"  seed {f['seed']}: kept epoch {f['kept_epoch']}, held-out error "
                     f"{f['held_out_error']:.4f} (start {f['start_held_out_error']:.4f}; "
                     f"within {r['residual_epochs']} epochs: {b['held_out_error']:.4f} at "
                     f"epoch {b['epoch']}), {f['seconds']:.0f}s")
    for move, apart in zip(r["move"], r["apart"]):
        moved = ", ".join(f"{m:.3f}" for m in move["from_policy_in_use"])
        pairs = ", ".join(f"{p['distance']:.3f} (seeds {p['seeds'][0]}, {p['seeds'][1]})"
                          for p in apart["pairs"])
        lines.append(f"  {move['rows']}: each fit moved {moved} stds from the policy in use; "
                     f"fits apart {pairs}")
    return lines
