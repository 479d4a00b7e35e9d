"""The boundary the layout promises: the algorithm and the plumbing import no Ray."""

import subprocess
import sys

CHECK = """
import importlib, pkgutil, sys
import polish_dist.algorithm as algorithm
names = [m.name for m in pkgutil.walk_packages(algorithm.__path__, "polish_dist.algorithm.")]
names += ["polish_dist.config", "polish_dist.run_dir", "polish_dist.checkpoint",
          "polish_dist.metrics", "polish_dist.seeds", "polish_dist.errors", "polish_dist.runtime",
          "polish_dist.distributed.telemetry", "polish_dist.reference", "polish_dist.testing",
          "polish_dist.testing.faulty_env"]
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


def _import_graph() -> dict[str, set[str]]:
    """Which of the package's modules each one imports (at its top or inside a function)."""
    import ast
    from pathlib import Path

    modules = {}
    for path in Path("polish_dist").rglob("*.py"):
        name = ".".join(path.with_suffix("").parts)
        modules[name.removesuffix(".__init__")] = path
    graph = {m: set() for m in modules}
    for m, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                named = {f"{node.module}.{a.name}" for a in node.names} | {node.module}
                graph[m] |= (named & modules.keys()) - {m}  # (a package's own submodules)
            elif isinstance(node, ast.Import):
                graph[m] |= {a.name for a in node.names} & modules.keys()
    return graph


def test_no_module_imports_itself_through_others():
    graph = _import_graph()
    assert len(graph) >= 60

    def reaches(start, goal, seen):
        for nxt in graph[start] - seen:
            if nxt == goal or reaches(nxt, goal, seen | {nxt}):
                return True
        return False

    cycles = sorted(m for m in graph if reaches(m, m, set()))
    assert not cycles, f"import cycles through {cycles}"


def test_the_algorithm_imports_nothing_above_it():
    # POLISH itself is the bottom layer: the config, the metrics, the reference loop and the
    # Ray roles compose it, never the other way round (errors and seeds are leaves)
    leaves = {"polish_dist.errors", "polish_dist.seeds"}
    up = {m: sorted(t for t in targets if not t.startswith("polish_dist.algorithm")
                    and t not in leaves)
          for m, targets in _import_graph().items() if m.startswith("polish_dist.algorithm")}
    assert not {m: t for m, t in up.items() if t}
