"""Figure 3a / 3b: the search's return improvement over the policy, and the KL between the
search's action distribution and the policy, against the segment length t, from one policy.

For each seed, the policy is rolled out; every state of those trajectories is a candidate start
and, for each t, the segments start at s_0, s_t, ... (Algorithm 1) and run on the MCTS worker
pool. Each segment's improvement is the search's return minus the policy's own return over the
same t steps from the same start: against its mean action first (what a deterministic
evaluation sees, so what the policy can gain by imitating the search), and against its sampled
actions as it is rolled out (the paper's J(pi) for the stochastic policy).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from polish_dist.config import Config
from polish_dist.studies.tables import write_csv
from polish_dist.metrics import Display
from polish_dist.seeds import derive_seed

T_VALUES = (1, 4, 32, 256, 1000)


def run_figure3(config: Config, init: str, out: Path, t_values=T_VALUES, trajectories: int = 2,
                seeds=(0, 1), display: Display | None = None) -> dict:
    from polish_dist.algorithm.envs import make_env
    from polish_dist.algorithm.policy import Policy
    from polish_dist.algorithm.rollout import rollout
    from polish_dist.distributed.pool import SearchPool, SegmentTask

    display = display or Display()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    T = config.env.max_episode_steps
    t_values = [t for t in t_values if t <= T] or [T]
    env = make_env(config.env)
    policy = Policy.load_sb3(init)
    policy.check_fits(env.obs_dim, env.act_dim, env.env_id)
    rows = []
    with SearchPool(config) as pool:
        weights_ref = pool.put(policy.to_weights(0))
        fast = policy.numpy()
        for seed in seeds:
            trajs = [rollout(env, fast, 1, derive_seed(seed, "figure3", j))
                     for j in range(trajectories)]
            for t in t_values:
                tasks = [SegmentTask((j, i), traj.starts[i * t],
                                     derive_seed(seed, "segment", t, j, i))
                         for j, traj in enumerate(trajs)
                         for i in range(len(traj.starts[::t]))]
                outcomes, wall = pool.search(
                    weights_ref, tasks, t,
                    on_progress=lambda d, n, t=t, seed=seed: display.status(
                        f"[figure 3] seed {seed} t={t}: {d}/{n} segments"))
                for o in outcomes:
                    s = o.summary
                    rows.append({"env": config.env.id, "seed": seed, "t": t,
                                 "trajectory": o.key[0], "segment": o.key[1], "steps": s.steps,
                                 "search_return": s.search_return,
                                 "policy_return": s.policy_return,
                                 "policy_mean_action_return": s.policy_mean_return,
                                 "improvement": s.search_return - s.policy_return,
                                 "improvement_over_mean_action":
                                     s.search_return - s.policy_mean_return,
                                 "kl": s.kl, "seconds": s.seconds})
                mine = [r for r in rows if r["t"] == t and r["seed"] == seed]
                display.line(f"[figure 3] seed {seed} t={t}: {len(outcomes)} segments in "
                             f"{wall:.1f}s, over the mean action "
                             f"{np.mean([r['improvement_over_mean_action'] for r in mine]):+.2f}, "
                             f"KL {np.mean([r['kl'] for r in mine]):.3f}")
    return write_figure3(rows, out)


def summarize(rows: list[dict]) -> list[dict]:
    out = []
    for env_id in sorted({r["env"] for r in rows}):
        for t in sorted({r["t"] for r in rows if r["env"] == env_id}):
            sel = [r for r in rows if r["env"] == env_id and r["t"] == t]
            imp = np.array([r["improvement"] for r in sel])
            imp_m = np.array([r["improvement_over_mean_action"] for r in sel])
            mean_ret = np.array([r["policy_mean_action_return"] for r in sel])
            kl = np.array([r["kl"] for r in sel])
            per_seed = [np.mean([r["improvement"] for r in sel if r["seed"] == s])
                        for s in sorted({r["seed"] for r in sel})]
            out.append({"env": env_id, "t": t, "segments": len(sel),
                        "mean_action_improvement_mean": float(imp_m.mean()),
                        "mean_action_improvement_std": float(imp_m.std()),
                        "mean_action_improvement_pct": float(
                            100 * imp_m.sum() / max(abs(mean_ret).sum(), 1e-9)),
                        "ahead_of_mean_action": float(np.mean(imp_m > 0)),
                        "improvement_mean": float(imp.mean()), "improvement_std": float(imp.std()),
                        "improvement_per_step": float(imp.sum() / sum(r["steps"] for r in sel)),
                        "improvement_seed_std": float(np.std(per_seed)),
                        "kl_mean": float(kl.mean()), "kl_std": float(kl.std()),
                        "search_return_mean": float(np.mean([r["search_return"] for r in sel])),
                        "policy_return_mean": float(np.mean([r["policy_return"] for r in sel])),
                        "segment_seconds_mean": float(np.mean([r["seconds"] for r in sel]))})
    return out


def write_figure3(rows: list[dict], out: Path) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "figure3_segments.csv", rows)
    summary = summarize(rows)
    write_csv(out / "figure3.csv", summary)
    envs = sorted({s["env"] for s in summary})
    fig, axes = plt.subplots(len(envs), 2, figsize=(10, 3.8 * len(envs)), squeeze=False)
    for i, env_id in enumerate(envs):
        sel = [s for s in summary if s["env"] == env_id]
        t = np.array([s["t"] for s in sel])
        for ax, keys, label, title in (
                (axes[i][0], [("mean_action_improvement", "over the mean action", "tab:red"),
                              ("improvement", "over sampled actions", "tab:gray")],
                 "search return - policy return", f"(a) {env_id}: search improvement"),
                (axes[i][1], [("kl", "mean over segments", "tab:red")],
                 "KL(policy || search target)", f"(b) {env_id}: KL between policy and search")):
            for key, name, color in keys:
                m = np.array([s[f"{key}_mean"] for s in sel])
                sd = np.array([s[f"{key}_std"] for s in sel])
                ax.plot(t, m, "o-", color=color, label=f"{name} (±1 std over segments)")
                ax.fill_between(t, m - sd, m + sd, color=color, alpha=0.15)
            key = keys[0][0]
            ax.set_xscale("log")
            ax.set_xticks(t)
            ax.set_xticklabels([str(v) for v in t])
            ax.set_xlabel("segment length t")
            ax.set_ylabel(label)
            ax.set_title(title, fontsize=10)
            ax.grid(alpha=0.3)
            if key == "improvement":
                ax.axhline(0, color="black", lw=0.8)
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "figure3.png", dpi=120)
    plt.close(fig)
    lines = ["| env | t | segments | over the mean action (mean ± std) | % of its return | "
             "ahead of it | over sampled actions (mean ± std) | KL (mean ± std) | "
             "search return | sampled policy return |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for s in summary:
        lines.append(f"| {s['env']} | {s['t']} | {s['segments']} | "
                     f"{s['mean_action_improvement_mean']:+.2f} ± "
                     f"{s['mean_action_improvement_std']:.2f} | "
                     f"{s['mean_action_improvement_pct']:+.2f}% | "
                     f"{100 * s['ahead_of_mean_action']:.0f}% | {s['improvement_mean']:+.2f} "
                     f"± {s['improvement_std']:.2f} | "
                     f"{s['kl_mean']:.3f} ± {s['kl_std']:.3f} | {s['search_return_mean']:.1f} | "
                     f"{s['policy_return_mean']:.1f} |")
    table = "\n".join(lines) + "\n"
    (out / "figure3.md").write_text(table)
    return {"png": out / "figure3.png", "csv": out / "figure3.csv", "table": table}
