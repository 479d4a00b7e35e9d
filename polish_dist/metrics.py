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
