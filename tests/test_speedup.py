"""The speedup benchmark end to end on a tiny budget, and the emulated-physics env."""

import json
import time

import numpy as np
import pytest

from polish_dist.algorithm.search.settings import SearchConfig
from polish_dist.studies.speedup import SpeedupSpec, run_speedup
from polish_dist.distributed.driver import release_schedule
from polish_dist.algorithm.envs.emulated import EmulatedEnv, calibrate_step_seconds


def test_emulated_env_takes_its_calibrated_time_with_almost_no_cpu():
    env = EmulatedEnv("Ant-v5", step_seconds=2e-3)
    assert (env.obs_dim, env.act_dim) == (105, 8)
    env.reset(seed=0)
    snap = env.snapshot()
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(10):
        env.expand(snap, np.zeros((16, 8)))  # 160 env steps
    for _ in range(40):
        env.step(np.zeros(8))  # 40 more
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    # never less than the calibrated time; more only by late wake-ups, which a loaded machine
    # (CI beside other work) delays by tens of ms: the deadline pays them back but the last
    assert 0.97 * 200 * 2e-3 <= wall < 1.5 * 200 * 2e-3
    assert cpu < 0.1 * wall


def test_emulated_env_snapshots_round_trip():
    env = EmulatedEnv("Hopper-v5", step_seconds=1e-5)
    env.reset(seed=1)
    env.step(np.ones(3) * 0.2)
    snap = env.snapshot()
    a = [env.step(np.full(3, 0.1 * i)).obs for i in range(3)]
    env.restore(snap)
    b = [env.step(np.full(3, 0.1 * i)).obs for i in range(3)]
    np.testing.assert_array_equal(np.array(a), np.array(b))
    children = env.expand(snap, np.array([[0.0] * 3, [0.3] * 3]))
    assert children.obs.shape == (2, 11) and not np.array_equal(children.obs[0], children.obs[1])


def test_calibration_measures_physics_time():
    step = calibrate_step_seconds("Hopper-v5", steps=200)
    assert 5e-6 < step < 5e-3


def test_machine_parallel_efficiency_times_plain_processes():
    from polish_dist.studies.speedup import machine_parallel_efficiency
    from polish_dist.algorithm.search.settings import SearchConfig

    eff = machine_parallel_efficiency("Hopper-v5", {}, 2, steps=4,
                                      settings=SearchConfig(num_actions=4, simulations=2))
    assert 0.2 < eff < 2.0
    # a process that dies is reported, not waited on
    from polish_dist.errors import PolishError

    began = time.perf_counter()
    with pytest.raises(PolishError, match="machine check on NoSuchEnv-v0"):
        machine_parallel_efficiency("NoSuchEnv-v0", {}, 2, steps=2)
    assert time.perf_counter() - began < 60


def test_release_schedule():
    assert release_schedule([0] * 4, [1, 1, 1, 1], 2) == 2
    assert release_schedule([0] * 4, [3, 1, 1, 1], 2) == 3
    assert release_schedule([0] * 10, [1] * 10, 32) == 1
    # a segment can't start before its start state exists
    assert release_schedule([0, 0, 5], [1, 1, 1], 2) == 6
    assert release_schedule([0, 0.5, 1.0], [2, 2, 2], 32) == 3


def test_model_schedules_pipelined_and_unpipelined_from_the_same_segment_times():
    from polish_dist.studies.speedup import run_model

    one = {"t": 4, "workers": 1, "pipeline": True, "segments": 4, "datagen_s": 4.05,
           "iteration_s": 4.2, "segment_seconds": [1.0] * 4, "segment_release": [0, .1, .2, .3],
           "ideal_s": 4.0, "rollout_s": 0.4, "train_s": 0.1, "broadcast_s": 0.01,
           "ray_overhead_s": 0.05, "search_env_steps": 100}
    spec = SpeedupSpec(t_values=[4], model_workers=[4], pipeline=[True, False])
    rows = {(r["workers"], r["pipeline"]): r for r in run_model(spec, [one])}
    # 0.05 s fixed cost (fitted on the one-worker run) + the last segment, released at 0.3 s
    assert rows[4, True]["datagen_s"] == pytest.approx(1.35)
    assert rows[4, True]["iteration_s"] == pytest.approx(1.46)
    # unpipelined: every segment starts at once, but only after the 0.4 s rollout
    assert rows[4, False]["datagen_s"] == pytest.approx(1.05)
    assert rows[4, False]["iteration_s"] == pytest.approx(1.56)
    assert rows[1, False]["iteration_s"] == pytest.approx(4.05 + 0.4 + 0.11)


@pytest.mark.slow
def test_speedup_benchmark_runs_and_writes_its_table(ray_local, tmp_path):
    spec = SpeedupSpec(env="Hopper-v5", t_values=[4, 20], workers=[1, 2], episode_steps=20,
                       search=SearchConfig(num_actions=4, simulations=2, q_normalization="tree"),
                       pipeline=[True], modes=["real", "model"],
                       model_workers=[8, 32], out=tmp_path / "speedup",
                       env_kwargs={"terminate_when_unhealthy": False})
    result = run_speedup(spec)
    rows = result["rows"]
    real = [r for r in rows if r["mode"] == "real"]
    model = [r for r in rows if r["mode"] == "model"]
    assert {(r["t"], r["workers"]) for r in real} == {(4, 1), (20, 1), (4, 2), (20, 2)}
    assert {r["workers"] for r in model} == {1, 8, 32}
    for r in real:
        assert r["datagen_s"] > 0 and r["iteration_s"] >= r["datagen_s"] * 0.5
        assert r["ideal_s"] <= r["datagen_s"] * 1.05
    # contention shows in each segment's own time; the model gives every worker its own core
    assert all(r["segment_slowdown"] == pytest.approx(1.0) for r in real if r["workers"] == 1)
    assert all(0.5 < r["segment_slowdown"] < 5 for r in real)
    assert all(r["segment_slowdown"] == pytest.approx(1.0) for r in model)
    # t = T on one worker is the global search itself
    g = next(r for r in real if r["t"] == 20 and r["workers"] == 1)
    assert g["speedup_datagen"] == pytest.approx(1.0)
    assert (tmp_path / "speedup" / "speedup.png").is_file()
    assert "| real | 4 | 2 |" in (tmp_path / "speedup" / "speedup.md").read_text()
    saved = json.loads((tmp_path / "speedup" / "speedup.json").read_text())
    assert {"mode", "env", "t", "workers", "datagen_s", "iteration_s", "ideal_s",
            "speedup_datagen", "speedup_iteration", "efficiency"} <= set(saved[0])


@pytest.mark.slow
def test_emulated_cluster_benchmark_runs_in_its_own_ray(tmp_path):
    """Several Ray nodes on this machine and the emulated env; in a subprocess, because it
    starts its own multi-node Ray cluster."""
    import subprocess
    import sys
    from pathlib import Path

    exe = Path(sys.executable).parent / "polish-dist"
    out = tmp_path / "emulated"
    proc = subprocess.run(
        [str(exe), "bench", "speedup", "--mode", "emulated", "--env", "Hopper-v5", "--t", "5",
         "20", "--episode-steps", "20", "--num-actions", "4", "--simulations", "2",
         "--emulated-workers", "2", "4", "--emulated-nodes", "2", "--emulate-scale", "20",
         "--pipeline", "on", "--out", str(out), "--json", str(tmp_path / "rows.json")],
        capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    rows = json.loads((tmp_path / "rows.json").read_text())
    assert {r["mode"] for r in rows} == {"emulated"}
    assert {(r["t"], r["workers"]) for r in rows} >= {(5, 2), (5, 4), (20, 1)}
    four = next(r for r in rows if r["t"] == 5 and r["workers"] == 4)
    assert four["speedup_datagen"] > 1.5  # 4 segments on 4 emulated workers beat one search
    notes = json.loads((out / "speedup_notes.json").read_text())
    assert notes["emulate_scale"] == 20 and notes["calibrated_step_us"] > 0
    assert notes["model_check"]


def test_speedup_refuses_trajectories_too_short_for_its_workers(capsys):
    # A fresh Hopper policy falls within ~20 steps: at t = 32 that is one start state, which
    # two workers can't share. The benchmark says so instead of reporting a "speedup" of 1.
    from polish_dist.cli import main

    rc = main(["bench", "speedup", "--env", "Hopper-v5", "--t", "32", "--workers", "1", "2",
               "--mode", "real", "--env-kwargs", "{}", "--out", "unused"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "t = 32 gives 1 start state(s) for up to 2 workers" in err


def test_speedup_defaults_to_full_length_trajectories():
    from polish_dist.studies.speedup import SpeedupSpec, check_start_states
    from polish_dist.commands.bench_cluster import _full_length_kwargs

    kwargs = _full_length_kwargs("Hopper-v5")
    assert kwargs == {"terminate_when_unhealthy": False}
    counts = check_start_states(SpeedupSpec(t_values=[32, 1000], workers=[1, 2],
                                            env_kwargs=kwargs))
    assert counts == {32: 32, 1000: 1}


def test_worker_gaps_are_each_workers_waits_between_its_segments():
    from polish_dist.studies.speedup import worker_gaps

    # worker 0 ran [0, 1], [1, 1.5], [2, 3]; worker 1 ran [0, 4], [5, 6] (listed out of order)
    gaps = worker_gaps([0, 0, 1, 1, 0], [0.0, 2.0, 0.0, 5.0, 1.0], [1.0, 3.0, 4.0, 6.0, 1.5])
    assert sorted(gaps) == [0.0, 0.5, 1.0]
