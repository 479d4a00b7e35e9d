"""polish-dist: POLISH (Policy Optimization by Local Improvement through Search) on Ray.

The names below load on first use, so a worker process that imports one submodule doesn't pay
for torch and stable-baselines3 unless it needs them.
"""

from importlib import import_module

_EXPORTS = {
    "train": "polish_dist.api", "evaluate": "polish_dist.api", "load_policy": "polish_dist.api",
    "resolve_checkpoint": "polish_dist.api", "Config": "polish_dist.config",
    "load_config": "polish_dist.config", "Snapshot": "polish_dist.algorithm.envs.snapshot_env",
    "SnapshotEnv": "polish_dist.algorithm.envs.snapshot_env", "PolishError": "polish_dist.errors",
    "Policy": "polish_dist.algorithm.policy", "SearchConfig": "polish_dist.algorithm.search.settings",
    "SegmentResult": "polish_dist.algorithm.segments", "run_segment": "polish_dist.algorithm.segments",
    "start_indices": "polish_dist.algorithm.segments",
}
__all__ = sorted(_EXPORTS)
__version__ = "0.1.0"


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'polish_dist' has no attribute {name!r}")


def __dir__():
    return __all__
