"""What software a run was made with, recorded in its ``run.json``.

A deterministic evaluation of the same policy on the same resets moves when the physics or the
numerics underneath change (Walker2d's start policy read 4973.76 on 30 resets before a
reinstall and 4972.50 after it, with the same polish-dist commit): over chaotic contact
dynamics a last-bit difference grows into a different episode. A run therefore records the
versions that decide its numbers, and a resume under different ones says so, since the
iterations after it are not the ones the first software would have made.
"""

from __future__ import annotations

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


def _git_commit(source: Path) -> str | None:
    """The source tree's commit, with ``+dirty`` when tracked files differ from it; None when
    the package is not a git checkout (a wheel install) or git is missing."""
    try:
        head = subprocess.run(["git", "-C", str(source), "rev-parse", "HEAD"],
                              capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(source), "status", "--porcelain",
                                "--untracked-files=no", "--", "polish_dist"],
                               capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def software() -> dict:
    """The Python version, each of ``PACKAGES``' installed version (None where absent) and the
    polish-dist source tree's git commit (None outside a checkout)."""
    source = Path(__file__).resolve().parent.parent
    return {"python": platform.python_version(),
            "packages": {name: _version(name) for name in PACKAGES},
            "git_commit": _git_commit(source)}


def differences(recorded: dict | None, now: dict) -> list[str]:
    """``name recorded -> now`` for each recorded version that differs from ``now``'s (the
    commit and Python included); empty when nothing was recorded (a run from before
    ``software`` was kept) or nothing changed."""
    if not recorded:
        return []
    pairs = [("python", recorded.get("python"), now.get("python")),
             ("git commit", recorded.get("git_commit"), now.get("git_commit"))]
    old, new = recorded.get("packages", {}), now.get("packages", {})
    pairs += [(name, old.get(name), new.get(name)) for name in sorted(set(old) | set(new))]
    return [f"{name} {a} -> {b}" for name, a, b in pairs if a != b]
