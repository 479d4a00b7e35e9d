"""The boundary the layout promises: the algorithm and the plumbing import no Ray."""

import subprocess
import sys

CHECK = """
import importlib, pkgutil, sys
import polish_dist.algorithm as algorithm
names = [m.name for m in pkgutil.walk_packages(algorithm.__path__, "polish_dist.algorithm.")]
names += ["polish_dist.config", "polish_dist.run_dir", "polish_dist.checkpoint",
          "polish_dist.metrics", "polish_dist.seeds", "polish_dist.errors", "polish_dist.runtime",
          "polish_dist.distributed.telemetry"]
for name in names:
    importlib.import_module(name)
ray = sorted(m for m in sys.modules if m == "ray" or m.startswith("ray."))
print(len(names), "modules;", "ray modules:", ray[:5])
sys.exit(1 if ray else 0)
"""


def test_the_algorithm_package_imports_no_ray():
    proc = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert int(proc.stdout.split()[0]) >= 20  # the walk found the package's modules


def test_both_envs_satisfy_the_snapshot_model():
    from polish_dist.algorithm.envs.emulated import EmulatedEnv
    from polish_dist.algorithm.envs.model import SnapshotModel
    from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv

    assert isinstance(SnapshotEnv("Hopper-v5"), SnapshotModel)
    assert isinstance(EmulatedEnv("Hopper-v5", step_seconds=1e-6), SnapshotModel)


def test_the_readme_names_every_distributed_file():
    from pathlib import Path

    readme = Path("README.md").read_text()
    table = readme[readme.index("| role | file |"):readme.index("The layout shows")]
    for path in sorted(Path("polish_dist/distributed").glob("*.py")):
        if path.name != "__init__.py":
            assert path.name in table, f"README's role table doesn't name {path.name}"
