"""What a run shows and leaves: TensorBoard scalars, ``metrics.jsonl``, and the live display."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from polish_dist import metric_keys as mk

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
            self.writer.add_histogram(mk.SEGMENTS_SECONDS, np.asarray(segment_seconds), iteration)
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
                      verdict, previous: dict, rollout_version: int) -> dict:
    """The numbers an iteration is judged by, under the same names in the driver's metrics and
    the reference loop's rows: its rollouts (anything with ``episode_return`` and ``length``;
    ``rollout_version``, the version of the weights that made them),
    its segments' summaries (``SegmentSummary`` or ``SegmentResult``: the same fields), its
    training (``TrainStats``), its evaluation (mean, std) and its validation (a ``Verdict`` or
    None); ``previous``, the run's last row, carries the step totals on."""
    search = np.array([s.search_return for s in segments])
    sampled = np.array([s.policy_return for s in segments])
    mean_action = np.array([s.policy_mean_return for s in segments])
    rollout_steps = int(sum(tr.length for tr in trajectories))
    row = {
        "iteration": it,
        mk.EVAL_RETURN_MEAN: ev[0], mk.EVAL_RETURN_STD: ev[1],
        mk.ROLLOUT_RETURN_MEAN: float(np.mean([tr.episode_return for tr in trajectories])),
        mk.ROLLOUT_LENGTH_MEAN: float(np.mean([tr.length for tr in trajectories])),
        mk.ROLLOUT_POLICY_VERSION: int(rollout_version),
        mk.SEARCH_SEGMENTS: len(segments),
        mk.SEARCH_RETURN_MEAN: float(search.mean()),
        mk.SEARCH_POLICY_RETURN_MEAN: float(sampled.mean()),
        mk.SEARCH_POLICY_MEAN_ACTION_RETURN_MEAN: float(mean_action.mean()),
        mk.SEARCH_IMPROVEMENT_MEAN: float((search - sampled).mean()),
        mk.SEARCH_IMPROVEMENT_STD: float((search - sampled).std()),
        # what a deterministic evaluation would see: the search against the mean action
        mk.SEARCH_IMPROVEMENT_OVER_MEAN_ACTION: float((search - mean_action).mean()),
        mk.SEARCH_IMPROVEMENT_OVER_MEAN_ACTION_PCT: float(
            100 * (search - mean_action).sum() / max(abs(mean_action).sum(), 1e-9)),
        mk.SEARCH_KL_MEAN: float(np.mean([s.kl for s in segments])),
        mk.SEARCH_SEGMENT_ADVANTAGE_MEAN: float(np.mean([s.segment_advantage for s in segments])),
        mk.SEARCH_SEGMENTS_BETTER: float(np.mean([s.segment_advantage > 0 for s in segments])),
        # the guard: the share of segments whose search it kept, and their return-to-go
        # over the mean action's (nan when it is off)
        mk.SEARCH_ACCEPTED_SHARE: float(np.mean([s.accepted for s in segments])),
        mk.SEARCH_RETURN_TO_GO_GAIN: float(np.mean([s.return_to_go - s.policy_return_to_go
                                                   for s in segments])),
        mk.SEARCH_ENV_STEPS: int(sum(s.env_steps for s in segments)),
        mk.SEARCH_GUARD_ENV_STEPS: int(sum(s.guard_env_steps for s in segments)),
        **train.row(),
        **validation_row(verdict),
    }
    row.update(env_step_counts(previous, rollout_steps, row[mk.ENV_STEPS_VALIDATION],
                               row[mk.SEARCH_ENV_STEPS] + row[mk.SEARCH_GUARD_ENV_STEPS]))
    return row


def env_step_counts(previous: dict, rollout: int, validation: int, simulated: int) -> dict:
    """An iteration's env steps, and the run's so far (``previous``: the last row). Real steps
    are the policy's rollouts and the validation episodes, what a method without a simulator
    would pay too; simulated steps are the search's and its guard's (snapshot and restore).
    Evaluation episodes are reported apart and counted in neither."""
    def so_far(key, add):
        return int(previous.get(key, 0)) + int(add)

    return {mk.ENV_STEPS_ROLLOUT: int(rollout), mk.ENV_STEPS_VALIDATION: int(validation),
            mk.ENV_STEPS_SEARCH: int(simulated),
            mk.ENV_STEPS_REAL_TOTAL: so_far(mk.ENV_STEPS_REAL_TOTAL, rollout + validation),
            mk.ENV_STEPS_SEARCH_TOTAL: so_far(mk.ENV_STEPS_SEARCH_TOTAL, simulated),
            mk.ENV_STEPS_TOTAL: so_far(mk.ENV_STEPS_TOTAL, rollout + validation + simulated)}


def validation_row(verdict) -> dict:
    """The keep-or-undo decision's numbers (``validation.Verdict``, or None when it is off)."""
    if verdict is None:
        return {mk.TRAIN_ACCEPTED: None, mk.VALIDATION_RETURN_MEAN: None,
                mk.VALIDATION_INCUMBENT_MEAN: None, mk.VALIDATION_EPISODES: 0,
                mk.ENV_STEPS_VALIDATION: 0}
    return {mk.TRAIN_ACCEPTED: float(verdict.kept), mk.VALIDATION_RETURN_MEAN: verdict.candidate,
            mk.VALIDATION_INCUMBENT_MEAN: verdict.incumbent,
            mk.VALIDATION_EPISODES: verdict.episodes, mk.ENV_STEPS_VALIDATION: verdict.env_steps}


def initial_row(ev: tuple[float, float], bar: float | None, validation_steps: int) -> dict:
    """Iteration 0: the initial policy's evaluation, and (ratchet validation) its first bar."""
    return {"iteration": 0, mk.EVAL_RETURN_MEAN: ev[0], mk.EVAL_RETURN_STD: ev[1],
            mk.VALIDATION_RETURN_MEAN: bar,
            **env_step_counts({}, 0, validation_steps, 0)}
