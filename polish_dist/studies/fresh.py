"""Each finished run's final policy on the same fresh episodes: figure 2's second look.

Figure 2's finals are each run's own evaluation (``eval.episodes`` from ``eval.seed``), the
episodes every iteration was evaluated on, so the figure's curves may have been read off
them. A fresh block of reset seeds (``--fresh-seed``, apart from the evaluation's and the
validation's) run by the initial policy and by every final gives each method's finals on
start states no decision saw, paired by reset seed: the same episode from the same state for
the start and for every method and seed.

Each policy's returns are written beside its run (``fresh_resets/final_<seed>.json``; the
start's in ``<out>/<env>/fresh_resets/start_<seed>.json``), in ``polish-dist eval
--returns``' format, and read back rather than run again: docs/results keeps these files
and not the checkpoints. A file of another block or length is refused, not overwritten.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from polish_dist.errors import PolishError

FRESH_DIR = "fresh_resets"
DEFAULT_SEED = 6_000_000  # (evaluation: 1,000,000 on; validation: 2,000,000 or 10M x (seed + 1))


@dataclass(frozen=True)
class FreshSpec:
    episodes: int
    seed: int = DEFAULT_SEED
    horizon: int | None = None  # T (None: the policy's own run's, else the env's limit)

    def __post_init__(self):
        if self.episodes < 1:
            raise PolishError(f"--fresh-episodes {self.episodes}: must be >= 1")
        if self.seed < 0:
            raise PolishError(f"--fresh-seed {self.seed}: must be >= 0")


def final_path(logdir: Path, spec: FreshSpec) -> Path:
    return logdir / FRESH_DIR / f"final_{spec.seed}.json"


def start_path(env_dir: Path, spec: FreshSpec) -> Path:
    return env_dir / FRESH_DIR / f"start_{spec.seed}.json"


def final_policy(logdir: Path, method: str) -> Path | None:
    """What a finished run handed back: PPO's ``ppo.zip``, a search method's newest checkpoint
    (its last iteration's); None where it was not kept."""
    from polish_dist.checkpoint import latest_checkpoint

    if method.startswith("ppo"):
        path = logdir / "ppo.zip"
        return path if path.is_file() else None
    return latest_checkpoint(logdir / "checkpoints")


@dataclass(frozen=True)
class Episodes:
    """One policy's fresh episodes, by reset seed: returns, and lengths where the file has them
    (those written before they were kept have not)."""
    returns: np.ndarray
    lengths: np.ndarray | None
    horizon: int | None

    def mean(self) -> float:
        return float(self.returns.mean())

    def cut_short(self) -> int | None:
        """How many ended before T: the env terminated them (a fall, on Hopper and
        Walker2d); None where the lengths were not kept."""
        if self.lengths is None or self.horizon is None:
            return None
        return int((self.lengths < self.horizon).sum())


def read_returns(path: Path, spec: FreshSpec) -> Episodes | None:
    """The episodes a file holds, if it is there; one of other episodes is refused."""
    if not path.is_file():
        return None
    row = json.loads(path.read_text())
    if (row.get("episodes"), row.get("seeds_from")) != (spec.episodes, spec.seed) or (
            spec.horizon is not None and row.get("T") != spec.horizon):
        raise PolishError(f"{path} holds {row.get('episodes')} episodes from seed "
                          f"{row.get('seeds_from')} at T = {row.get('T')}, where this asks "
                          f"{spec.episodes} from {spec.seed} at T = {spec.horizon}: give "
                          "another --fresh-seed, or move the file away")
    lengths = row.get("lengths")
    return Episodes(np.asarray(row["returns"], dtype=np.float64),
                    None if lengths is None else np.asarray(lengths), row.get("T"))


def fresh_returns(path: Path, policy: str | Path | None, env_id: str,
                  spec: FreshSpec) -> Episodes | None:
    """``policy``'s mean-action returns on the spec's episodes: read from ``path``, or run and
    written there; None when there is neither the file nor a policy to run."""
    got = read_returns(path, spec)
    if got is not None or policy is None:
        return got
    from polish_dist.api import evaluate_episodes, evaluation_horizon

    horizon = evaluation_horizon(policy, spec.horizon, env_id)
    runs = evaluate_episodes(policy, episodes=spec.episodes, env_id=env_id, seed=spec.seed,
                             max_episode_steps=horizon)
    returns, lengths = [float(r) for r, _ in runs], [int(n) for _, n in runs]
    write_returns(path, {"policy": str(policy), "env": env_id, "T": horizon,
                         "actions": "mean action", "seeds_from": spec.seed,
                         "episodes": spec.episodes, "returns": returns, "lengths": lengths})
    return Episodes(np.asarray(returns), np.asarray(lengths), horizon)


def write_returns(path: Path, row: dict) -> None:
    """Each episode's return by reset seed (``polish-dist eval --returns``' file), so that two
    policies evaluated from the same seed pair by reset; written whole or not at all."""
    from polish_dist.checkpoint import atomic_write

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, json.dumps(row, indent=1).encode())


def start_returns(env_dir: Path, init: str | None, env_id: str,
                  spec: FreshSpec) -> Episodes | None:
    """The initial policy's: its own file, else one a seed's directory holds (the layout the
    first of these evaluations were written in), else run from ``init``."""
    own = start_path(env_dir, spec)
    if not own.is_file():
        for legacy in sorted(env_dir.glob(f"*/seed_*/{FRESH_DIR}/start_{spec.seed}.json")):
            return read_returns(legacy, spec)
    return fresh_returns(own, init, env_id, spec)


@dataclass(frozen=True)
class Paired:
    """A final against the start on the same episodes: the mean of the per-episode
    differences, its 95% half-width and the two-sided paired t-test's p."""
    mean: float
    diff: float
    half: float
    p: float


def paired(final: np.ndarray, start: np.ndarray) -> Paired:
    from scipy import stats

    final, start = np.asarray(final, dtype=np.float64), np.asarray(start, dtype=np.float64)
    d = final - start
    half = float(stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d)))
    p = float(stats.ttest_rel(final, start).pvalue) if d.std() > 0 else \
        (1.0 if d.mean() == 0 else 0.0)
    return Paired(float(final.mean()), float(d.mean()), half, p)


def _cut_short(episodes) -> str:
    n = [e.cut_short() for e in episodes]
    return "" if any(x is None for x in n) else ", ".join(str(x) for x in n)


def fresh_table(finals: dict, starts: dict, labels: dict, spec: FreshSpec,
                against: str | None = None) -> str:
    """``finals``: (env, method) -> {seed: ``Episodes``}; ``starts``: env -> ``Episodes`` or
    None. One line per env and method (each seed's mean, how many of its episodes ended
    before T, and against the start paired by episode), then ``against`` beside each other
    method over seeds (Welch, as figure 2's finals; ``against`` by default ``stats.subject``
    of the methods present)."""
    from polish_dist.studies.stats import comparison_lines, subject

    against = against or subject((m for _, m in finals), labels)
    lines = [f"Every final on the same {spec.episodes} fresh episodes (reset seeds "
             f"{spec.seed} on, mean action), the start's beside it:", "",
             "| env | method | seeds | mean over seeds | per seed | ended before T, per seed "
             "| against the start, per seed (paired by episode: difference ± 95%, p) |",
             "| --- | --- | ---: | ---: | --- | --- | --- |"]
    for env_id in sorted({e for e, _ in finals}):
        start = starts.get(env_id)
        if start is not None:
            lines.append(f"| {env_id} | the start | | {start.mean():.1f} | | "
                         f"{_cut_short([start])} | |")
        for method in [m for m in labels if (env_id, m) in finals]:
            runs = [e for _, e in sorted(finals[env_id, method].items())]
            seeds = sorted(finals[env_id, method])
            means = [e.mean() for e in runs]
            vs = ""
            if start is not None:
                vs = "; ".join(f"{s}: {q.diff:+.0f} ± {q.half:.0f} (p = {q.p:.2g})"
                               for s, q in zip(seeds, (paired(e.returns, start.returns)
                                                       for e in runs)))
            lines.append(f"| {env_id} | {labels[method]} | {len(means)} | {np.mean(means):.1f} "
                         f"| {', '.join(f'{m:.0f}' for m in means)} | {_cut_short(runs)} "
                         f"| {vs} |")
    means = {key: {seed: e.mean() for seed, e in by_seed.items()}
             for key, by_seed in finals.items()}
    lines += [""] + comparison_lines(
        means, labels, against, f"{labels[against]} against each other method on the fresh "
        "episodes (each seed's mean; Welch's t-test, 95% interval of the difference of means):")
    return "\n".join(lines) + "\n"
