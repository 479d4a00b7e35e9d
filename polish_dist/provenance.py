"""What software a run was made with, recorded in its ``run.json``.

A deterministic evaluation of the same policy on the same resets moves when the physics or the
numerics underneath change (Walker2d's start policy read 4973.76 on 30 resets before a
reinstall and 4972.50 after it, with the same polish-dist commit): over chaotic contact
dynamics a last-bit difference grows into a different episode. A run therefore records the
versions that decide its numbers, and a resume under different ones says so, since the
iterations after it are not the ones the first software would have made.
"""

from __future__ import annotations

import hashlib
import platform
import subprocess
from importlib import metadata
from pathlib import Path

# The distributions whose version changes a run's numbers (physics, numerics, the policy and
# the PPO baseline) or its scheduling.
PACKAGES = ("polish-dist", "mujoco", "gymnasium", "numpy", "torch", "stable-baselines3", "ray")


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def _git(source: Path, *args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(source), *args], capture_output=True, text=True,
                             timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def _git_source(source: Path) -> tuple[str | None, str | None]:
    """The checkout's commit, and the git tree of its ``polish_dist/`` (what decides the numbers:
    a commit that changes only the docs keeps it); where files there differ from it (edited,
    or new and not ignored), ``+dirty-`` and a hash of those differences, so that two
    different edits of the same tree don't read as the same software. (None, None) when the
    package is not a git checkout (a wheel install) or git is missing."""
    commit = _git(source, "rev-parse", "HEAD")
    tree = _git(source, "rev-parse", "HEAD:polish_dist")
    if commit is None or tree is None:
        return None, None
    diff = _git(source, "diff", "HEAD", "--binary", "--", "polish_dist")
    new = _git(source, "ls-files", "--others", "--exclude-standard", "--", "polish_dist")
    if not (diff or new):
        return commit, tree
    h = hashlib.sha256((diff or "").encode())
    for name in sorted((new or "").splitlines()):
        h.update(name.encode() + b"\0" + (source / name).read_bytes())
    return commit, f"{tree}+dirty-{h.hexdigest()[:12]}"


def software() -> dict:
    """The Python version, each of ``PACKAGES``' installed version (None where absent), and
    the polish-dist checkout's git commit and package tree (None outside a checkout)."""
    commit, tree = _git_source(Path(__file__).resolve().parent.parent)
    return {"python": platform.python_version(),
            "packages": {name: _version(name) for name in PACKAGES},
            "git_commit": commit, "source_tree": tree}


def differences(recorded: dict | None, now: dict) -> list[str]:
    """``name recorded -> now`` for each recorded version that differs from ``now``'s (Python
    and the package's source tree included, not the commit: one that changes only the docs
    changes no number); empty when nothing was recorded (a run from before ``software`` was
    kept) or nothing changed."""
    if not recorded:
        return []
    pairs = [("python", recorded.get("python"), now.get("python")),
             ("polish_dist tree", recorded.get("source_tree"), now.get("source_tree"))]
    old, new = recorded.get("packages", {}), now.get("packages", {})
    pairs += [(name, old.get(name), new.get(name)) for name in sorted(set(old) | set(new))]
    return [f"{name} {a} -> {b}" for name, a, b in pairs if a != b]
