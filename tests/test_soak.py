"""Faults of every kind in one run: a short soak (the full one: polish-dist bench soak)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.slow
def test_kills_a_hang_and_a_node_removal_together_change_nothing(tmp_path):
    # Its own emulated cluster (ray.cluster_utils), in a fresh process: 4 MCTS workers on 2
    # nodes; the schedule (seed 0) kills a busy worker, hangs one, removes a node.
    out = tmp_path / "soak.md"
    exe = Path(sys.executable).parent / "polish-dist"
    proc = subprocess.run(
        [str(exe), "bench", "soak", "--workers", "4", "--nodes", "2", "--iterations", "4",
         "--episode-steps", "80", "--rollouts", "2", "--segment-timeout", "8",
         "--kills", "1", "--hangs", "1", "--node-removals", "1", "--out", str(out)],
        capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    result = json.loads(out.with_suffix(".json").read_text())
    assert sorted(kind for _, _, kind, _, _ in result["fired"]) == ["hang", "kill", "node"]
    assert result["same_weights"] and result["same_segments_every_iteration"]
    assert result["timeouts"] >= 1 and result["retries"] >= 2
