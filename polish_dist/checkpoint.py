"""Checkpoints: one directory per iteration, written atomically, with a checksummed manifest.

A checkpoint is written into a temporary directory (every file fsynced), then renamed into
place, then ``LATEST`` is replaced atomically. A kill at any moment leaves the previous
checkpoint loadable; a truncated or corrupt file fails its checksum with a clear error.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import uuid
from pathlib import Path

from polish_dist.errors import CheckpointError

MANIFEST = "MANIFEST.json"
LATEST = "LATEST"


def _fsync_write(path: Path, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    _fsync_write(tmp, data)
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def checkpoint_name(iteration: int) -> str:
    return f"iter_{iteration:05d}"


def write_checkpoint(root: str | os.PathLike, iteration: int, files: dict[str, bytes]) -> Path:
    """Write ``files`` as the checkpoint of ``iteration`` under ``root``; returns its path."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    final = root / checkpoint_name(iteration)
    tmp = root / f".tmp-{final.name}-{uuid.uuid4().hex}"
    tmp.mkdir()
    manifest = {}
    for name, data in files.items():
        _fsync_write(tmp / name, data)
        manifest[name] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
    _fsync_write(tmp / MANIFEST, json.dumps({"iteration": iteration, "files": manifest},
                                             indent=1).encode())
    _fsync_dir(tmp)
    if final.exists():  # left by a run killed between the rename and LATEST: replace it
        trash = root / f".trash-{final.name}-{uuid.uuid4().hex}"
        os.replace(final, trash)
        shutil.rmtree(trash, ignore_errors=True)
    os.replace(tmp, final)
    _fsync_dir(root)
    atomic_write(root / LATEST, final.name.encode())
    return final


def read_checkpoint(path: str | os.PathLike) -> dict[str, bytes]:
    """All files of one checkpoint directory, each verified against the manifest."""
    path = Path(path)
    mpath = path / MANIFEST
    if not mpath.is_file():
        raise CheckpointError(f"{path} is not a complete checkpoint (no {MANIFEST})")
    try:
        manifest = json.loads(mpath.read_text())["files"]
    except (ValueError, KeyError) as exc:
        raise CheckpointError(f"{mpath} is corrupt: {exc}") from None
    files = {}
    for name, meta in manifest.items():
        fpath = path / name
        if not fpath.is_file():
            raise CheckpointError(f"checkpoint {path} is missing {name}")
        data = fpath.read_bytes()
        if len(data) != meta["bytes"] or hashlib.sha256(data).hexdigest() != meta["sha256"]:
            raise CheckpointError(f"checkpoint file {fpath} is corrupt or truncated "
                                  f"({len(data)} bytes, expected {meta['bytes']})")
        files[name] = data
    return files


def list_checkpoints(root: str | os.PathLike) -> list[Path]:
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith("iter_"))


def latest_checkpoint(root: str | os.PathLike) -> Path | None:
    """The checkpoint ``LATEST`` names, or else the newest complete one; None if there is none."""
    root = Path(root)
    pointer = root / LATEST
    if pointer.is_file():
        candidate = root / pointer.read_text().strip()
        if (candidate / MANIFEST).is_file():
            return candidate
    complete = [p for p in list_checkpoints(root) if (p / MANIFEST).is_file()]
    return complete[-1] if complete else None


def newest_intact_checkpoint(root: str | os.PathLike) -> tuple[Path | None, list[tuple[Path, str]]]:
    """The newest checkpoint whose every file verifies (the one ``LATEST`` names first), and the
    newer ones skipped on the way, each with why. Damaged checkpoints are left as they are."""
    root = Path(root)
    ordered = sorted((p for p in list_checkpoints(root) if (p / MANIFEST).is_file()),
                     reverse=True)
    latest = latest_checkpoint(root)
    if latest in ordered:
        ordered.remove(latest)
        ordered.insert(0, latest)
    skipped = []
    for path in ordered:
        try:
            read_checkpoint(path)
        except CheckpointError as exc:
            skipped.append((path, str(exc).splitlines()[0]))
            continue
        return path, skipped
    return None, skipped


DAMAGED = "damaged"


def set_aside(ckpt: Path) -> Path:
    """Move a damaged checkpoint into ``<root>/damaged/`` (never deleted: a resumed run would
    otherwise write its iteration over it, or prune it), named apart from any set aside before."""
    ckpt = Path(ckpt)
    dest_root = ckpt.parent / DAMAGED
    dest_root.mkdir(exist_ok=True)
    dest = dest_root / ckpt.name
    if dest.exists():
        dest = dest_root / f"{ckpt.name}-{uuid.uuid4().hex[:8]}"
    os.replace(ckpt, dest)
    _fsync_dir(ckpt.parent)
    return dest


def describe_skipped(skipped: list[tuple[Path, str]]) -> str:
    return "; ".join(f"skipped {p.name}: {why}" for p, why in skipped)


BEST = "BEST"


def prune_checkpoints(root: str | os.PathLike, keep: int | None,
                      best_iteration: int | None = None) -> list[Path]:
    """Remove all but the newest ``keep`` checkpoints and the best one (``best_iteration``, which
    ``BEST`` then names); ``keep`` None keeps everything. Returns what was removed."""
    root = Path(root)
    if best_iteration is not None and (root / checkpoint_name(best_iteration) / MANIFEST).is_file():
        atomic_write(root / BEST, checkpoint_name(best_iteration).encode())
    if keep is None:
        return []
    complete = [p for p in list_checkpoints(root) if (p / MANIFEST).is_file()]
    latest = latest_checkpoint(root)
    spare = {p.name for p in complete[-keep:]} if keep > 0 else set()
    if best_iteration is not None:
        spare.add(checkpoint_name(best_iteration))
    if latest is not None:
        spare.add(latest.name)  # never the one a --resume would read
    removed = []
    for p in complete:
        if p.name not in spare:
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


def best_checkpoint(root: str | os.PathLike) -> Path | None:
    root = Path(root)
    pointer = root / BEST
    if pointer.is_file():
        candidate = root / pointer.read_text().strip()
        if (candidate / MANIFEST).is_file():
            return candidate
    return None
