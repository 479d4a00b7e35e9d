"""A run's directory and what may be done with it: start a new run, resume one, or refuse.

``plan_run`` resolves the config once (the file, then the overrides; for a resume, the run's own
saved config with what a resume may change) and checks the log directory read-only, before any
Ray process starts: a directory holding a run is never overwritten without ``overwrite``, a
resume needs a complete checkpoint, and a directory another process is running in is refused
(``RunLock``). What it returns is all the driver needs.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import socket
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from polish_dist.checkpoint import (atomic_write, describe_skipped, newest_intact_checkpoint,
                                    prune_checkpoints, read_checkpoint, write_checkpoint)
from polish_dist.config import (Config, dump_config, from_dict, load_config, resume_config,
                                with_overrides)
from polish_dist.errors import CheckpointError, PolishError
from polish_dist.provenance import differences, software

RUN_FILE = "run.json"
CHECKPOINTS = "checkpoints"
# held (flock) by the process running in the directory for as long as it runs; the kernel lets
# go of it when that process ends however it ends, so a crashed run leaves nothing to clear
LOCK_FILE = ".run.lock"


class RunLock:
    """The log directory claimed by one run at a time. A second run, resume or overwrite of a
    directory that a live process is writing (two ``figure`` processes given the same seed, a
    resume typed while the run still goes) would interleave two runs' checkpoints or delete
    the live one's; it is refused in one line naming the holder instead."""

    def __init__(self, logdir: Path):
        self.logdir = Path(logdir)
        self.path = self.logdir / LOCK_FILE
        self._fd: int | None = None

    def acquire(self) -> "RunLock":
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        self._take(fd)
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                 "since": time.strftime("%Y-%m-%d %H:%M:%S")}).encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def check_free(self) -> None:
        """Refuse, as ``acquire`` would, without writing anything (the planning is read-only)."""
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except FileNotFoundError:
            return
        self._take(fd)
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)

    def _take(self, fd: int) -> None:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = json.loads(os.pread(fd, 4096, 0) or b"{}")
                who = f"pid {holder['pid']} on {holder['host']}, since {holder['since']}"
            except (ValueError, KeyError, TypeError):
                who = "its holder unrecorded"
            os.close(fd)
            raise PolishError(f"log directory {self.logdir} is in use by a run still going "
                              f"({who}); wait for it to end, or choose another (--logdir, or "
                              "run.logdir)") from None


@dataclass
class RunPlan:
    config: Config
    logdir: Path
    overwrite: bool  # remove the run already there once every check has passed
    resume_from: Path | None = None  # the checkpoint a resume starts from
    files: dict | None = None  # its files (verified)
    state: dict | None = None  # its state.json
    # newer checkpoints a resume passed over (damaged: a file missing, truncated or corrupt),
    # each with why; they are left in place
    skipped: list | None = None

    @property
    def start_iteration(self) -> int:
        return int(self.state["iteration"]) + 1 if self.state else 1


def open_run_dir(plan: RunPlan, obs_dim: int, act_dim: int) -> list[str]:
    """Make the plan's directory ready for the run (once every check has passed): the run
    already there removed if the plan overwrites it, ``config.yaml`` written, and for a new run
    ``run.json`` (what it is, for the figure and eval commands, and the software it is made
    with). A resume under other software than the run's adds an entry to ``run.json``'s
    ``resumes`` and returns what changed (``name old -> new``), else ``[]``. The caller holds
    the directory's ``RunLock``, which an overwrite keeps."""
    if plan.overwrite and holds_run(plan.logdir):
        for entry in plan.logdir.iterdir():
            if entry.name == LOCK_FILE:
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
    plan.logdir.mkdir(parents=True, exist_ok=True)
    (plan.logdir / "config.yaml").write_text(dump_config(plan.config))
    now = software()
    run_file = plan.logdir / RUN_FILE
    if plan.resume_from is None:
        atomic_write(run_file, json.dumps(
            {"env": plan.config.env.id, "created": time.time(),
             "obs_dim": obs_dim, "act_dim": act_dim, "software": now}, indent=1).encode())
        return []
    try:
        run = json.loads(run_file.read_text())
    except (OSError, ValueError):
        return []  # (a run from before run.json, or one whose run.json is gone: nothing to compare)
    changed = differences(run.get("software"), now)
    if changed:
        run.setdefault("resumes", []).append(
            {"at": time.time(), "iteration": plan.start_iteration, "software": now,
             "changed": changed})
        atomic_write(run_file, json.dumps(run, indent=1).encode())
    return changed


def holds_run(logdir: Path) -> bool:
    return (logdir / RUN_FILE).is_file() or (logdir / CHECKPOINTS).is_dir()


def checkpoint_state(ckpt: Path) -> tuple[dict, dict]:
    files = read_checkpoint(ckpt)
    try:
        state = json.loads(files["state.json"])
    except (KeyError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {ckpt} has no readable state.json: {exc}") from None
    return files, state


def save_checkpoint(logdir: Path, iteration: int, files: dict[str, bytes], state: dict,
                    keep: int | None, best: int | None) -> Path:
    """The iteration's checkpoint: the learner's ``files`` and the driver's ``state`` (read back
    by ``checkpoint_state``), written atomically; then all but the newest ``keep`` and the
    ``best`` iteration's are removed."""
    files = {**files, "state.json": json.dumps(state, default=_json_default).encode()}
    path = write_checkpoint(logdir / CHECKPOINTS, iteration, files)
    prune_checkpoints(logdir / CHECKPOINTS, keep, best)
    return path


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(type(o).__name__)


def check_writable(logdir: Path) -> None:
    """A one-line error, before anything starts, when ``logdir`` can't be made or written.
    Probed by making (and removing) a file or directory there, since permission bits don't
    tell (root passes them; /proc and read-only mounts refuse anyway)."""
    logdir = Path(logdir)
    if logdir.exists() and not logdir.is_dir():
        raise PolishError(f"log directory {logdir} is a file, not a directory")
    base = logdir
    while not base.exists():
        base = base.parent
    if not base.is_dir():
        raise PolishError(f"log directory {logdir} can't be made: {base} is a file")
    try:
        if base == logdir:
            fd, probe = tempfile.mkstemp(dir=logdir, prefix=".write-check-")
            os.close(fd)
            os.remove(probe)
        else:
            os.rmdir(tempfile.mkdtemp(dir=base, prefix=".write-check-"))
    except OSError as exc:
        what = "written" if base == logdir else f"made (in {base})"
        raise PolishError(f"log directory {logdir} can't be {what}: "
                          f"{exc.strerror or exc}") from None


def plan_run(config: Config | str | os.PathLike | None = None, overrides=(), *,
             resume: bool = False, overwrite: bool = False) -> RunPlan:
    """``config``: a ``Config``, a YAML file, or None (the defaults; for a resume, the run's
    own config). ``overrides`` as ``config.from_dict`` takes them."""
    if isinstance(config, Config):
        given = with_overrides(config, overrides)
    elif config is None and resume:
        # the run's own config, found from the log directory the overrides name
        logdir = Path(load_config(None, overrides).run.logdir)
        given = with_overrides(_saved_config(logdir), overrides)
    else:
        given = load_config(config, overrides)
    logdir = Path(given.run.logdir)
    check_writable(logdir)
    RunLock(logdir).check_free()
    if resume:
        if not holds_run(logdir):
            raise PolishError(f"--resume: {logdir} holds no run to resume")
        ckpt, skipped = newest_intact_checkpoint(logdir / CHECKPOINTS)
        if ckpt is None:
            raise CheckpointError(_none_intact(logdir, skipped))
        files, state = checkpoint_state(ckpt)
        return RunPlan(resume_config(from_dict(state["config"]), given), logdir, False, ckpt,
                       files, state, skipped)
    if holds_run(logdir) and not overwrite:
        raise PolishError(f"log directory {logdir} already holds a run; continue it "
                          "(--resume, or train(..., resume=True)), replace it (--overwrite, "
                          "or overwrite=True), or choose another (--logdir, or run.logdir)")
    return RunPlan(given, logdir, overwrite)


def _none_intact(logdir: Path, skipped: list) -> str:
    if skipped:
        return f"--resume: {logdir} has no intact checkpoint ({describe_skipped(skipped)})"
    return f"--resume: {logdir} has no complete checkpoint"


def _saved_config(logdir: Path) -> Config:
    ckpt, skipped = newest_intact_checkpoint(logdir / CHECKPOINTS)
    if ckpt is not None:
        return from_dict(checkpoint_state(ckpt)[1]["config"])
    if not holds_run(logdir):
        raise PolishError(f"--resume: {logdir} holds no run to resume")
    raise CheckpointError(_none_intact(logdir, skipped))
