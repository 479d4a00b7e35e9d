"""What a run shows and leaves: TensorBoard scalars, ``metrics.jsonl``, and the live display."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

METRICS_FILE = "metrics.jsonl"


class MetricsLog:
    """TensorBoard event files plus one JSON line per iteration (what the figure commands read)."""

    def __init__(self, logdir: Path, purge_step: int | None = None):
        from torch.utils.tensorboard import SummaryWriter

        self.logdir = Path(logdir)
        self.writer = SummaryWriter(str(self.logdir), purge_step=purge_step)
        self.jsonl = self.logdir / METRICS_FILE
        if purge_step is not None and self.jsonl.is_file():
            # Drop lines of iterations that will be redone (written after the last checkpoint).
            keep = [line for line in self.jsonl.read_text().splitlines()
                    if line.strip() and json.loads(line)["iteration"] < purge_step]
            self.jsonl.write_text("".join(line + "\n" for line in keep))

    def log(self, iteration: int, scalars: dict[str, float], segment_seconds=None,
            extra: dict | None = None) -> None:
        """Scalars to TensorBoard and ``metrics.jsonl``; ``extra`` (lists) to the JSON line only."""
        for key, value in scalars.items():
            if value is not None and np.isfinite(value):
                self.writer.add_scalar(key, value, iteration)
        if segment_seconds is not None and len(segment_seconds):
            # Figure 3c's distribution: each segment's search time this iteration.
            self.writer.add_histogram("segments/seconds", np.asarray(segment_seconds), iteration)
        self.writer.flush()
        row = {"iteration": iteration, **{k: v for k, v in scalars.items() if v is not None},
               **(extra or {})}
        with open(self.jsonl, "a") as f:
            f.write(json.dumps(row) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def close(self) -> None:
        self.writer.close()


def read_metrics(logdir: str | os.PathLike) -> list[dict]:
    path = Path(logdir) / METRICS_FILE
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


class Display:
    """A live status line on a terminal (rewritten in place); throttled plain lines elsewhere."""

    def __init__(self, stream=None, enabled: bool = True, min_interval: float = 10.0):
        self.stream = stream or sys.stdout
        self.enabled = enabled
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.min_interval = 0.1 if self.tty else min_interval
        self._last = 0.0
        self._width = 0

    def status(self, text: str, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self._last < self.min_interval:
            return
        self._last = now
        if self.tty:
            pad = max(0, self._width - len(text))
            self.stream.write("\r" + text + " " * pad)
            self._width = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def line(self, text: str) -> None:
        if not self.enabled:
            return
        if self.tty and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self._width = 0
        self.stream.write(text + "\n")
        self.stream.flush()
        self._last = 0.0


# ---------------------------------------------------------------- the numbers every loop reports
def iteration_metrics(it: int, trajectories, segments, train, ev: tuple[float, float],
                      verdict, previous: dict) -> dict:
    """The numbers an iteration is judged by, under the same names in the driver's metrics and
    the reference loop's rows: its rollouts (anything with ``episode_return`` and ``length``),
    its segments' summaries (``SegmentSummary`` or ``SegmentResult``: the same fields), its
    training (``TrainStats``), its evaluation (mean, std) and its validation (a ``Verdict`` or
    None); ``previous``, the run's last row, carries the step totals on."""
    search = np.array([s.search_return for s in segments])
    sampled = np.array([s.policy_return for s in segments])
    mean_action = np.array([s.policy_mean_return for s in segments])
    rollout_steps = int(sum(tr.length for tr in trajectories))
    row = {
        "iteration": it,
        "eval/return_mean": ev[0], "eval/return_std": ev[1],
        "rollout/return_mean": float(np.mean([tr.episode_return for tr in trajectories])),
        "rollout/length_mean": float(np.mean([tr.length for tr in trajectories])),
        "search/segments": len(segments),
        "search/return_mean": float(search.mean()),
        "search/policy_return_mean": float(sampled.mean()),
        "search/policy_mean_action_return_mean": float(mean_action.mean()),
        "search/improvement_mean": float((search - sampled).mean()),
        "search/improvement_std": float((search - sampled).std()),
        # what a deterministic evaluation would see: the search against the mean action
        "search/improvement_over_mean_action": float((search - mean_action).mean()),
        "search/improvement_over_mean_action_pct": float(
            100 * (search - mean_action).sum() / max(abs(mean_action).sum(), 1e-9)),
        "search/kl_mean": float(np.mean([s.kl for s in segments])),
        "search/segment_advantage_mean": float(np.mean([s.segment_advantage for s in segments])),
        "search/segments_better": float(np.mean([s.segment_advantage > 0 for s in segments])),
        # the guard: the share of segments whose search it kept, and their return-to-go
        # over the mean action's (nan when it is off)
        "search/accepted_share": float(np.mean([s.accepted for s in segments])),
        "search/return_to_go_gain": float(np.mean([s.return_to_go - s.policy_return_to_go
                                                   for s in segments])),
        "search/env_steps": int(sum(s.env_steps for s in segments)),
        "search/guard_env_steps": int(sum(s.guard_env_steps for s in segments)),
        **train.row(),
        **validation_row(verdict),
    }
    row.update(env_step_counts(previous, rollout_steps, row["env_steps/validation"],
                               row["search/env_steps"] + row["search/guard_env_steps"]))
    return row


def env_step_counts(previous: dict, rollout: int, validation: int, simulated: int) -> dict:
    """An iteration's env steps, and the run's so far (``previous``: the last row). Real steps
    are the policy's rollouts and the validation episodes, what a method without a simulator
    would pay too; simulated steps are the search's and its guard's (snapshot and restore).
    Evaluation episodes are reported apart and counted in neither."""
    def so_far(key, add):
        return int(previous.get(key, 0)) + int(add)

    return {"env_steps/rollout": int(rollout), "env_steps/validation": int(validation),
            "env_steps/search": int(simulated),
            "env_steps/real_total": so_far("env_steps/real_total", rollout + validation),
            "env_steps/search_total": so_far("env_steps/search_total", simulated),
            "env_steps/total": so_far("env_steps/total", rollout + validation + simulated)}


def validation_row(verdict) -> dict:
    """The keep-or-undo decision's numbers (``validation.Verdict``, or None when it is off)."""
    if verdict is None:
        return {"train/accepted": None, "validation/return_mean": None,
                "validation/incumbent_mean": None, "env_steps/validation": 0}
    return {"train/accepted": float(verdict.kept), "validation/return_mean": verdict.candidate,
            "validation/incumbent_mean": verdict.incumbent,
            "env_steps/validation": verdict.env_steps}


def initial_row(ev: tuple[float, float], bar: float | None, validation_steps: int) -> dict:
    """Iteration 0: the initial policy's evaluation, and (ratchet validation) its first bar."""
    return {"iteration": 0, "eval/return_mean": ev[0], "eval/return_std": ev[1],
            "validation/return_mean": bar,
            **env_step_counts({}, 0, validation_steps, 0)}
