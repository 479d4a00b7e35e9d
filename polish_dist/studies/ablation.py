"""Ablations on one machine, without Ray: each variant of the search or the learning step run on
the same start states, seeds and evaluation episodes, so their differences are the variants'.

- ``search_ablation``: the search alone, from a fixed policy. For each variant and t, every
  start state s_0, s_t, ... of the same rollouts is searched for t steps; each segment's return
  is compared with the policy's mean action (what a deterministic evaluation sees) and with the
  sampled policy, from the same start over the same t steps.
- ``learning_ablation``: whole POLISH runs (``reference.run_reference``) per variant and seed,
  evaluated every iteration on the same episodes; the table reports the change in evaluation
  return from the initial policy.

Runs are spread over worker processes (one torch thread each); every run's rows are written to
``out/<variant>/seed_<s>.jsonl`` as it goes, and a finished run is read rather than run again.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from pathlib import Path

import numpy as np

from polish_dist import metric_keys as mk
from polish_dist.config import Config, from_dict
from polish_dist.studies.tables import write_csv
from polish_dist.seeds import derive_seed


def _pool(processes: int):
    from polish_dist.runtime import one_torch_thread

    return mp.get_context("spawn").Pool(processes, initializer=one_torch_thread)


# ---------------------------------------------------------------------- the search alone
def _search_job(args) -> list[dict]:
    config_dict, init, name, t, seed, trajectories = args
    from polish_dist.config import from_dict
    from polish_dist.algorithm.policy import Policy
    from polish_dist.algorithm.envs import make_env
    from polish_dist.algorithm.rollout import rollout
    from polish_dist.algorithm.segments import run_segment

    config = from_dict(config_dict)
    env = make_env(config.env)
    policy = Policy.load_sb3(init).numpy()
    rows = []
    for j in range(trajectories):
        # Start states from the policy's own rollouts (sampled actions), as in Algorithm 1;
        # the same for every variant and t.
        traj = rollout(env, policy, 1, derive_seed(seed, "ablation-rollout", j))
        for i, start in enumerate(traj.starts[::t]):
            seg = run_segment(start, policy, t, config.search,
                              derive_seed(seed, "ablation-segment", t, j, i), env=env)
            rows.append({"variant": name, "t": t, "seed": seed, "trajectory": j, "segment": i,
                         "steps": len(seg), "search_return": seg.search_return,
                         "policy_return": seg.policy_return,
                         "policy_mean_return": seg.policy_mean_return, "kl": seg.kl,
                         "segment_advantage": seg.segment_advantage,
                         "terminated": seg.terminated})
    return rows


def search_ablation(base: Config, init: str, variants: dict[str, list[str]], t_values, seeds,
                    trajectories: int, out: Path, processes: int = 2) -> list[dict]:
    """Rows per segment for every (variant, t, seed); summary in ``out/search.csv``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = []
    for name, overrides in variants.items():
        cfg = variant_config(base, overrides)
        for t in t_values:
            for seed in seeds:
                jobs.append((cfg.to_dict(), init, name, t, seed, trajectories))
    with _pool(processes) as pool:
        rows = [r for part in pool.map(_search_job, jobs, chunksize=1) for r in part]
    write_csv(out / "search_segments.csv", rows)
    summary = summarize_search(rows)
    write_csv(out / "search.csv", summary)
    return summary


def summarize_search(rows: list[dict]) -> list[dict]:
    out = []
    for name in dict.fromkeys(r["variant"] for r in rows):
        for t in sorted({r["t"] for r in rows if r["variant"] == name}):
            sel = [r for r in rows if r["variant"] == name and r["t"] == t]
            s = np.array([r["search_return"] for r in sel])
            m = np.array([r["policy_mean_return"] for r in sel])
            p = np.array([r["policy_return"] for r in sel])
            per_seed = [100 * (s[i] - m[i]).sum() / abs(m[i]).sum() for i in
                        [np.array([r["seed"] == sd for r in sel]) for sd in
                         sorted({r["seed"] for r in sel})]]
            out.append({
                "variant": name, "t": t, "segments": len(sel),
                "over_mean_action_pct": float(100 * (s - m).sum() / abs(m).sum()),
                "over_mean_action_pct_seed_std": float(np.std(per_seed)),
                "over_mean_action": float((s - m).mean()),
                "ahead_of_mean_action": float(np.mean(s > m)),
                "segment_advantage": float(np.mean([r["segment_advantage"] for r in sel])),
                "segments_better": float(np.mean([r["segment_advantage"] > 0 for r in sel])),
                "over_sampled_pct": float(100 * (s - p).sum() / abs(p).sum()),
                "over_sampled": float((s - p).mean()),
                "kl": float(np.mean([r["kl"] for r in sel])),
            })
    return out


# ---------------------------------------------------------------------- whole runs
def _learning_job(args) -> str:
    config_dict, name, seed, path = args
    from polish_dist.config import from_dict
    from polish_dist.reference import run_reference

    path = Path(path)
    config = from_dict(config_dict)
    tmp = path.with_suffix(".partial")
    with open(tmp, "w") as f:
        def log(row):
            f.write(json.dumps({"variant": name, "seed": seed, **row}) + "\n")
            f.flush()

        run_reference(config, log=log)
    os.replace(tmp, path)
    return str(path)


def learning_ablation(base: Config, variants: dict[str, list[str]], seeds, out: Path,
                      processes: int = 2) -> list[dict]:
    out = Path(out)
    jobs = []
    for name, overrides in variants.items():
        (out / name).mkdir(parents=True, exist_ok=True)
        for seed in seeds:
            cfg = variant_config(base, [*overrides, f"run.seed={seed}"])
            path = out / name / f"seed_{seed}.jsonl"
            if not path.is_file():
                jobs.append((cfg.to_dict(), name, seed, str(path)))
    if jobs:
        with _pool(processes) as pool:
            list(pool.imap_unordered(_learning_job, jobs, chunksize=1))
    return summarize_learning(out, list(variants), seeds)


def read_run(path: Path) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def summarize_learning(out: Path, names, seeds, last: int = 3) -> list[dict]:
    """Per variant: the evaluation change from the initial policy, at the end (mean of the last
    ``last`` evaluations, which a single brittle evaluation can't swing) and per seed."""
    rows = []
    for name in names:
        finals, mins, starts, search_gain = [], [], [], []
        for seed in seeds:
            path = Path(out) / name / f"seed_{seed}.jsonl"
            if not path.is_file():
                continue
            hist = read_run(path)
            ev = [h[mk.EVAL_RETURN_MEAN] for h in hist if np.isfinite(h[mk.EVAL_RETURN_MEAN])]
            starts.append(ev[0])
            finals.append(np.mean(ev[-last:]) - ev[0])
            mins.append(min(ev[1:]) - ev[0] if len(ev) > 1 else 0.0)
            search_gain.append(np.mean([h[mk.SEARCH_IMPROVEMENT_OVER_MEAN_ACTION_PCT]
                                        for h in hist[1:]]))
        if not finals:
            continue
        rows.append({"variant": name, "seeds": len(finals), "initial": float(np.mean(starts)),
                     "final_change": float(np.mean(finals)),
                     "final_change_std": float(np.std(finals)),
                     "final_change_pct": float(100 * np.mean(finals) / np.mean(starts)),
                     "seeds_above_start": int(np.sum(np.array(finals) > 0)),
                     "worst_seed_change": float(np.min(finals)),
                     "worst_dip": float(np.min(mins)),
                     "search_over_mean_action_pct": float(np.mean(search_gain))})
    write_csv(Path(out) / "learning.csv", rows)
    return rows


def variant_config(base: Config, overrides) -> Config:
    """The base config with a variant's ``section.key=value`` overrides, validated."""
    return from_dict(base.to_dict(), list(overrides or []))


# ---------------------------------------------------------------------- one learning step
def _data_job(args) -> str:
    """The search data of one iteration from the initial policy (shared by every variant)."""
    config_dict, seed, path = args
    import pickle

    from polish_dist.algorithm.envs import make_env
    from polish_dist.algorithm.learning.learner import run_policy
    from polish_dist.config import from_dict
    from polish_dist.reference import iteration_segments

    config = from_dict(config_dict)
    env = make_env(config.env)
    policy = run_policy(config.policy, env, config.run.seed).numpy()
    # iteration 1 of a run with this seed
    trajectories, segments = iteration_segments(config.replace(**{"run.seed": seed}), env,
                                                policy, 1)
    for traj in trajectories:
        traj.starts = []
    with open(path, "wb") as f:
        pickle.dump({"segments": segments, "trajectories": trajectories}, f)
    return path


def _step_job(args) -> dict:
    config_dict, name, seed, data_path = args
    import pickle

    from polish_dist.config import from_dict
    from polish_dist.algorithm.envs import make_env
    from polish_dist.algorithm.learning.learner import run_policy
    from polish_dist.algorithm.rollout import episode_returns
    from polish_dist.reference import learner_for

    config = from_dict(config_dict)
    env = make_env(config.env)
    with open(data_path, "rb") as f:
        data = pickle.load(f)
    learner = learner_for(config, run_policy(config.policy, env, config.run.seed))
    stats = learner.train(data["segments"], 1, data["trajectories"])
    returns = episode_returns(env, learner.get_weights().numpy_policy(), config.eval.episodes,
                       config.eval.seed, True)
    return {"variant": name, "seed": seed, "eval": float(np.mean(returns)),
            **{k: getattr(stats, k) for k in ("kl_old", "mean_shift_std", "target_shift_std",
                                              "policy_std", "kl", "value_loss")}}


def step_ablation(base: Config, variants: dict[str, list[str]], seeds, out: Path,
                  processes: int = 2) -> list[dict]:
    """One training step per variant on the same search data (one iteration's, per seed, from
    the initial policy), each evaluated on the same episodes: the immediate effect of a target
    or a learning step, on many variants for the price of one search."""
    from polish_dist.algorithm.envs import make_env
    from polish_dist.algorithm.learning.learner import run_policy
    from polish_dist.algorithm.rollout import episode_returns

    out = Path(out)
    (out / "data").mkdir(parents=True, exist_ok=True)
    env = make_env(base.env)
    initial = float(np.mean(episode_returns(env, run_policy(base.policy, env, base.run.seed).numpy(), base.eval.episodes,
                                     base.eval.seed, True)))
    data_jobs = [(base.to_dict(), s, str(out / "data" / f"seed_{s}.pkl")) for s in seeds
                 if not (out / "data" / f"seed_{s}.pkl").is_file()]
    with _pool(processes) as pool:
        if data_jobs:
            list(pool.imap_unordered(_data_job, data_jobs, chunksize=1))
        jobs = [(variant_config(base, v).to_dict(), name, s,
                 str(out / "data" / f"seed_{s}.pkl")) for name, v in variants.items()
                for s in seeds]
        rows = pool.map(_step_job, jobs, chunksize=1)
    write_csv(out / "step_runs.csv", [{"initial": initial, **r} for r in rows])
    summary = []
    for name in variants:
        sel = [r for r in rows if r["variant"] == name]
        change = np.array([r["eval"] - initial for r in sel])
        summary.append({"variant": name, "initial": initial, "change": float(change.mean()),
                        "change_std": float(change.std()), "worst": float(change.min()),
                        **{k: float(np.mean([r[k] for r in sel if r[k] is not None]))
                           for k in ("kl_old", "mean_shift_std", "target_shift_std",
                                     "policy_std")}})
    write_csv(out / "step.csv", summary)
    return summary


def format_table(rows: list[dict], columns: list[str]) -> str:
    """A markdown table of ``columns``; floats to 3 significant decimals."""
    def cell(v):
        if isinstance(v, float):
            return f"{v:.3f}" if abs(v) < 100 else f"{v:.1f}"
        return str(v)

    lines = ["| " + " | ".join(columns) + " |", "|" + " --- |" * len(columns)]
    lines += ["| " + " | ".join(cell(r.get(c)) for c in columns) + " |" for r in rows]
    return "\n".join(lines)
