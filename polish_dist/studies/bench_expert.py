"""``polish-dist bench expert``: is the search expert better than the policy it is built on?

Two measurements, both against the policy's mean action (what a deterministic evaluation sees)
from the same states (``algorithm/expert.py``):

- whole episodes from fixed reset seeds (3000000 + i: no evaluation or validation uses them):
  return, length, falls, wall time and simulator steps per step taken;
- segments from start states of the policy's own rollouts (sampled actions, as POLISH rolls
  out; seeds 4000000 + j), every t-th state: the expert's segment then the mean action to T
  (return-to-go) against the mean action from the same start, and by segment reward alone,
  with 95% confidence intervals over the starts.

Work items run in ``jobs`` processes (each loads the policy once); every item is seeded by what
it is, so the figures don't depend on ``jobs``.
"""

from __future__ import annotations

import json
import math
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path

import numpy as np

from polish_dist.config import Config
from polish_dist.metrics import Display
from polish_dist.seeds import derive_seed
from polish_dist.studies.tables import write_csv

EPISODE_SEEDS = 3_000_000
ROLLOUT_SEEDS = 4_000_000

_WORKER: dict = {}


def load_env_and_policy(config: Config, init: str):
    """A study process's env and the policy it starts from (checked to fit it), one torch
    thread."""
    from polish_dist.algorithm.envs import make_env
    from polish_dist.algorithm.policy import Policy
    from polish_dist.runtime import one_torch_thread

    one_torch_thread()
    env = make_env(config.env)
    policy = Policy.load_sb3(init, config.policy.vecnormalize)
    policy.check_fits(env.obs_dim, env.act_dim, env.env_id)
    return env, policy


def _setup(config: Config, init: str) -> None:
    env, policy = load_env_and_policy(config, init)
    _WORKER.update(config=config, env=env, policy=policy.numpy())


def _episode(seed: int) -> dict:
    from polish_dist.algorithm.expert import expert_episode, mean_action_episode

    c, env, policy = _WORKER["config"], _WORKER["env"], _WORKER["policy"]
    base = mean_action_episode(env, policy, seed)
    e = expert_episode(env, policy, c.search, c.algo.segment_length, seed)
    return {"seed": seed, "mean_action_return": base.episode_return,
            "mean_action_length": base.length, "mean_action_fell": base.fell,
            "expert_return": e.episode_return, "expert_length": e.length,
            "expert_fell": e.fell, "segments": e.segments, "rejected": e.rejected,
            "seconds": e.seconds, "env_steps": e.env_steps,
            "ms_per_step": 1e3 * e.seconds / e.length,
            "env_steps_per_step": e.env_steps / e.length,
            "guard_env_steps_per_step": e.guard_env_steps / e.length}


def _starts(n_rollouts: int, t: int) -> list:
    from polish_dist.algorithm.rollout import rollout

    env, policy = _WORKER["env"], _WORKER["policy"]
    starts = []
    for j in range(n_rollouts):
        traj = rollout(env, policy, t, ROLLOUT_SEEDS + j)
        starts += [(j, i, s) for i, s in enumerate(traj.starts)]
    return starts


def _segment(item) -> dict:
    from polish_dist.algorithm.segments import run_segment

    t, j, i, start = item
    c, env, policy = _WORKER["config"], _WORKER["env"], _WORKER["policy"]
    seg = run_segment(start, policy, t, c.search, derive_seed(0, "bench-expert", t, j, i),
                      env=env, measure_return_to_go=True)
    return {"t": t, "rollout": j, "segment": i, "start_step": start.steps, "steps": len(seg),
            "search_return": seg.search_return, "mean_action_return": seg.policy_mean_return,
            "return_to_go": seg.return_to_go, "mean_action_return_to_go": seg.policy_return_to_go,
            "rtg_gain": seg.return_to_go - seg.policy_return_to_go,
            "segment_gain": seg.search_return - seg.policy_mean_return,
            "accepted": seg.accepted, "kl": seg.kl, "seconds": seg.seconds,
            "env_steps": seg.env_steps}


def interval(x) -> tuple[float, float]:
    """Mean and the half-width of its 95% confidence interval (Student's t: a handful of whole
    episodes is often all there is, where the normal approximation is far too narrow)."""
    from scipy import stats

    x = np.asarray(x, dtype=np.float64)
    if len(x) < 2:
        return float(x.mean()) if len(x) else float("nan"), float("nan")
    t = float(stats.t.ppf(0.975, len(x) - 1))
    return float(x.mean()), float(t * x.std(ddof=1) / math.sqrt(len(x)))


def pick(items: list, n: int) -> list:
    """``n`` items spread evenly over the list (all of them when it is shorter)."""
    if len(items) <= n:
        return items
    return [items[int(i)] for i in np.linspace(0, len(items) - 1, n).round()]


def bench_expert(config: Config, init: str, out: Path, episodes: int = 10, starts: int = 50,
                 t_values=None, rollouts: int = 8, jobs: int = 1,
                 display: Display | None = None) -> dict:
    display = display or Display()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_values = list(t_values or [config.algo.segment_length])
    _setup(config, init)  # here too: the start states are gathered in this process
    with ProcessPoolExecutor(max(1, jobs), initializer=_setup, initargs=(config, init)) as pool:
        seg_items = []
        for t in t_values:
            seg_items += [(t, j, i, s) for j, i, s in pick(_starts(rollouts, t), starts)]
        ep_rows, seg_rows = [], []
        ep_futures = [pool.submit(_episode, EPISODE_SEEDS + e) for e in range(episodes)]
        seg_futures = [pool.submit(_segment, item) for item in seg_items]
        for f in ep_futures:
            ep_rows.append(f.result())
            r = ep_rows[-1]
            display.line(f"[expert] episode {r['seed']}: mean action {r['mean_action_return']:.1f}"
                         f" ({r['mean_action_length']}{', fell' if r['mean_action_fell'] else ''})"
                         f", expert {r['expert_return']:.1f} ({r['expert_length']}"
                         f"{', fell' if r['expert_fell'] else ''}; {r['rejected']}/"
                         f"{r['segments']} segments rejected; {r['ms_per_step']:.1f} ms/step)")
        for n, f in enumerate(seg_futures, 1):
            seg_rows.append(f.result())
            display.status(f"[expert] segments {n}/{len(seg_futures)}")
    summary = summarize(config, init, ep_rows, seg_rows)
    if ep_rows:
        write_csv(out / "expert_episodes.csv", ep_rows)
    if seg_rows:
        write_csv(out / "expert_segments.csv", seg_rows)
    (out / "expert.json").write_text(json.dumps(summary, indent=1))
    table = format_summary(summary)
    (out / "expert.md").write_text(table)
    return {"summary": summary, "table": table, "out": out}


def summarize(config: Config, init: str, ep_rows: list[dict], seg_rows: list[dict]) -> dict:
    s = {"env": config.env.id, "T": config.env.max_episode_steps, "init": str(init),
         "t": config.algo.segment_length, "search": asdict(config.search),
         "episodes": len(ep_rows)}
    if ep_rows:
        m = np.array([r["mean_action_return"] for r in ep_rows])
        x = np.array([r["expert_return"] for r in ep_rows])
        s.update(mean_action_return=float(m.mean()), mean_action_std=float(m.std()),
                 mean_action_falls=int(sum(r["mean_action_fell"] for r in ep_rows)),
                 expert_return=float(x.mean()), expert_std=float(x.std()),
                 expert_falls=int(sum(r["expert_fell"] for r in ep_rows)),
                 expert_gain_pct=float(100 * (x.mean() - m.mean()) / abs(m.mean())),
                 expert_ahead=int(np.sum(x > m)), expert_behind=int(np.sum(x < m)),
                 rejected_share=float(sum(r["rejected"] for r in ep_rows)
                                      / max(1, sum(r["segments"] for r in ep_rows))),
                 ms_per_step=float(np.mean([r["ms_per_step"] for r in ep_rows])),
                 env_steps_per_step=float(np.mean([r["env_steps_per_step"] for r in ep_rows])),
                 guard_env_steps_per_step=float(np.mean([r.get("guard_env_steps_per_step", 0)
                                                         for r in ep_rows])))
    s["segments"] = []
    for t in sorted({r["t"] for r in seg_rows}):
        sel = [r for r in seg_rows if r["t"] == t]
        rtg, rtg_ci = interval([r["rtg_gain"] for r in sel])
        seg, seg_ci = interval([r["segment_gain"] for r in sel])
        base_rtg = np.mean([r["mean_action_return_to_go"] for r in sel])
        base_seg = np.mean([abs(r["mean_action_return"]) for r in sel])
        s["segments"].append({
            "t": t, "starts": len(sel), "rtg_gain": rtg, "rtg_gain_ci": rtg_ci,
            "rtg_gain_pct": float(100 * rtg / abs(base_rtg)) if base_rtg else float("nan"),
            "rtg_ahead": int(sum(r["rtg_gain"] > 0 for r in sel)),
            "rtg_behind": int(sum(r["rtg_gain"] < 0 for r in sel)),
            "segment_gain": seg, "segment_gain_ci": seg_ci,
            "segment_gain_pct": float(100 * seg / base_seg) if base_seg else float("nan"),
            "kl": float(np.mean([r["kl"] for r in sel])),
            "seconds": float(np.mean([r["seconds"] for r in sel]))})
    return s


def format_summary(s: dict) -> str:
    lines = [f"{s['env']} (T = {s['T']}, t = {s['t']}), policy {s['init']}; search "
             + ", ".join(f"{k} {v}" for k, v in s["search"].items()
                         if k in ("num_actions", "simulations", "rollout_steps", "sample_std",
                                  "guard"))]
    if s.get("episodes"):
        lines += ["", "| whole episodes | mean action | expert | gain | expert ahead / behind | "
                  "falls (mean action / expert) | segments rejected | ms per step | "
                  "sim steps per step |",
                  "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
                  f"| {s['episodes']} | {s['mean_action_return']:.1f} ± "
                  f"{s['mean_action_std']:.1f} | {s['expert_return']:.1f} ± {s['expert_std']:.1f}"
                  f" | {s['expert_gain_pct']:+.1f}% | {s['expert_ahead']} / {s['expert_behind']} |"
                  f" {s['mean_action_falls']} / {s['expert_falls']} | "
                  f"{100 * s['rejected_share']:.0f}% | {s['ms_per_step']:.1f} | "
                  f"{s['env_steps_per_step']:.0f} |"]
    if s["segments"]:
        lines += ["", "| t | starts | return-to-go over the mean action (95% CI) | % | ahead / "
                  "behind | segment reward over the mean action (95% CI) | % | KL |",
                  "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        for g in s["segments"]:
            lines.append(f"| {g['t']} | {g['starts']} | {g['rtg_gain']:+.1f} ± "
                         f"{g['rtg_gain_ci']:.1f} | {g['rtg_gain_pct']:+.1f}% | "
                         f"{g['rtg_ahead']} / {g['rtg_behind']} | {g['segment_gain']:+.2f} ± "
                         f"{g['segment_gain_ci']:.2f} | {g['segment_gain_pct']:+.1f}% | "
                         f"{g['kl']:.3f} |")
    return "\n".join(lines) + "\n"


def describe_search(search: dict) -> str:
    """A setting in a few words: the tree or the rollout expert, K, h, std floor, the guard."""
    if search["simulations"] > 0:
        what = f"tree K {search['num_actions']}, {search['simulations']} sims"
        what += f", h {search['rollout_steps']}" if search["rollout_steps"] else ", V leaves"
    else:
        what = f"rollout K {search['num_actions']}, h {search['rollout_steps']}"
    if search.get("sample_std"):
        what += f", std >= {search['sample_std']:g}"
    if search.get("refinements"):
        what += f", {search['refinements']} refinements"
    if search.get("smooth_samples"):
        what += f", Q over {search['smooth_samples']} + 1 states ({search['smooth_scale']:g})"
    return what + (", guarded" if search.get("guard", "none") != "none" else "")


def comparison_table(summaries: list[dict]) -> str:
    """One row per measured setting (``expert.json`` files), whole episodes and segments side by
    side: what ``bench expert --table`` prints."""
    lines = ["| policy | expert | episodes | mean action | expert | gain | falls (mean action / "
             "expert) | rejected | ms per step | sim steps per step | t | starts | "
             "return-to-go gain (95% CI) | ahead / behind | segment reward gain |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: "
             "| ---: | ---: | ---: |"]
    for s in summaries:
        policy = Path(s["init"]).parent.name
        segs = s["segments"] or [None]
        for g in segs:
            row = [policy, describe_search(s["search"])]
            if s.get("episodes"):
                row += [str(s["episodes"]), f"{s['mean_action_return']:.0f}",
                        f"{s['expert_return']:.0f} ± {s['expert_std']:.0f}",
                        f"{s['expert_gain_pct']:+.1f}%",
                        f"{s['mean_action_falls']} / {s['expert_falls']}",
                        f"{100 * s['rejected_share']:.0f}%", f"{s['ms_per_step']:.0f}",
                        f"{s['env_steps_per_step']:.0f}"]
            else:
                row += ["0"] + [""] * 7
            if g is not None:
                row += [str(g["t"]), str(g["starts"]),
                        f"{g['rtg_gain']:+.0f} ± {g['rtg_gain_ci']:.0f} "
                        f"({g['rtg_gain_pct']:+.1f}%)", f"{g['rtg_ahead']} / {g['rtg_behind']}",
                        f"{g['segment_gain_pct']:+.1f}%"]
            else:
                row += [""] * 5
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def read_summaries(paths) -> list[dict]:
    out = []
    for p in paths:
        p = Path(p)
        f = p / "expert.json" if p.is_dir() else p
        if not f.is_file():
            from polish_dist.errors import PolishError

            raise PolishError(f"bench expert --table: {p} holds no expert.json")
        out.append(json.loads(f.read_text()))
    return out


def default_jobs() -> int:
    return max(1, min(2, os.cpu_count() or 1))
