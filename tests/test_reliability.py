"""Faults injected into real runs: dead workers, a dead learner, a hung segment, a lost node,
a killed driver, torn checkpoint writes, bad input and numerical faults."""

import io
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import ray
import torch
import yaml

from polish_dist import train
from polish_dist.checkpoint import latest_checkpoint, read_checkpoint, write_checkpoint
from polish_dist.cli import main
from polish_dist.metrics import read_metrics
from polish_dist.testing import KillLearner, KillRolloutWorker, RemoveBusyNode, SignalBusyWorker

from conftest import tiny_config

# Heavier segments than the other tests' tiny config, so a fault lands while calls are in flight.
SLOW = {"search.num_actions": 16, "search.simulations": 8}


def _weights(logdir):
    files = read_checkpoint(latest_checkpoint(Path(logdir) / "checkpoints"))
    return torch.load(io.BytesIO(files["learner.pt"]), weights_only=False)["weights"]


def _assert_same_weights(a, b):
    wa, wb = _weights(a), _weights(b)
    assert wa.keys() == wb.keys()
    for key in wa:
        np.testing.assert_array_equal(wa[key], wb[key], err_msg=key)


@pytest.fixture(scope="module")
def reference(ray_local, tmp_path_factory):
    """Undisturbed runs to compare the faulty ones with, keyed by their overrides."""
    cache = {}

    def get(**overrides):
        key = tuple(sorted(overrides.items()))
        if key not in cache:
            logdir = tmp_path_factory.mktemp("ref")
            cache[key] = train(tiny_config(logdir / "run", **overrides), display=False)
        return cache[key]

    return get


@pytest.mark.slow
def test_hung_segment_is_cancelled_and_run_elsewhere(ray_local, reference, tmp_path):
    freezer = SignalBusyWorker(sig=signal.SIGSTOP)
    cfg = tiny_config(tmp_path / "run", **SLOW, **{"fault_tolerance.segment_timeout_s": 3.0})
    began = time.time()
    run = train(cfg, display=False, callbacks=[freezer])
    assert freezer.fired_at is not None
    assert run.history[1]["search/timeouts"] >= 1
    assert time.time() - began < 60
    _assert_same_weights(run.logdir, reference(**SLOW).logdir)


@pytest.mark.slow
def test_rollout_worker_killed_during_the_rollout(ray_local, reference, tmp_path):
    # Emulated physics (2 ms per step) makes the rollout long enough to be killed inside.
    emulated = {"run.emulate_step_s": 0.002}
    killer = KillRolloutWorker()
    run = train(tiny_config(tmp_path / "run", **emulated), display=False, callbacks=[killer])
    assert killer.fired
    ref = reference(**emulated)
    assert run.history[1]["search/segments"] == ref.history[1]["search/segments"]
    _assert_same_weights(run.logdir, ref.logdir)


@pytest.mark.slow
@pytest.mark.parametrize("during", ["train", "search"])
def test_learner_killed_is_restored_from_the_last_checkpoint(ray_local, reference, tmp_path,
                                                             during):
    # "search": the learner is idle when it dies and Ray has it back before the training call;
    # that call must not train the freshly constructed (initial) policy.
    killer = KillLearner(iteration=2, during=during)
    run = train(tiny_config(tmp_path / "run", **{"algo.iterations": 3}), display=False,
                callbacks=[killer])
    assert killer.fired and run.final["iteration"] == 3
    _assert_same_weights(run.logdir, reference(**{"algo.iterations": 3}).logdir)


# ---------------------------------------------------------------------- a node goes away
@pytest.fixture
def three_node_cluster(ray_local):
    """Head + 2 worker nodes on this machine, with Ray's health checks shortened so a lost
    node is noticed in seconds. The session's instance is paused meanwhile."""
    from ray.cluster_utils import Cluster

    ray.shutdown()
    fast = {"health_check_initial_delay_ms": 0, "health_check_period_ms": 500,
            "health_check_failure_threshold": 3}
    cluster = Cluster(initialize_head=True,
                      head_node_args={"num_cpus": 0, "_system_config": fast})
    nodes = [cluster.add_node(num_cpus=2) for _ in range(2)]
    cluster.wait_for_nodes()
    ray.init(address=cluster.address)
    try:
        yield cluster, nodes
    finally:
        ray.shutdown()
        cluster.shutdown()
        ray.init(address="local", num_cpus=2, include_dashboard=False, namespace="polish-dist-tests",
                 configure_logging=False)


@pytest.mark.slow
def test_worker_node_removed_mid_iteration(three_node_cluster, tmp_path):
    cluster, nodes = three_node_cluster
    remover = RemoveBusyNode(cluster, nodes)
    cfg = tiny_config(tmp_path / "run", **SLOW, **{"run.address": cluster.address})
    began = time.time()
    run = train(cfg, display=False, callbacks=[remover])
    assert remover.removed is not None
    assert run.finished and run.history[1]["search/retries"] >= 1
    assert time.time() - began < 120
    # The same data as without the fault: compare with a run on the surviving node alone.
    ref = train(tiny_config(tmp_path / "ref", **SLOW, **{"run.address": cluster.address}),
                display=False)
    _assert_same_weights(run.logdir, ref.logdir)


# ---------------------------------------------------------------------- the driver is killed
def _write_tiny_yaml(path: Path, logdir: Path, **run):
    data = yaml.safe_load(yaml.safe_dump(tiny_config(logdir).to_dict()))
    data["algo"]["iterations"] = 3
    # Emulated physics (3 ms per step, no termination): iterations of about 2 s, to kill inside.
    data["env"]["max_episode_steps"] = 80
    data["env"]["emulate_step_s"] = 0.003
    data["run"].update(run)
    path.write_text(yaml.safe_dump(data))


@pytest.mark.slow
def test_driver_killed_then_resumed_ends_with_the_uninterrupted_weights(ray_local, tmp_path):
    cfg_path = tmp_path / "run.yaml"
    logdir = tmp_path / "killed"
    _write_tiny_yaml(cfg_path, logdir)
    exe = Path(sys.executable).parent / "polish-dist"
    log = tmp_path / "killed.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([str(exe), "run", "--config", str(cfg_path)],
                                start_new_session=True, stdout=out, stderr=subprocess.STDOUT)
    try:
        deadline = time.time() + 600  # generous: a loaded 2-core machine starts Ray slowly
        while latest_checkpoint(logdir / "checkpoints") is None:
            # Iteration 2 starts the moment checkpoint 1 is written: kill inside it.
            assert time.time() < deadline, "no first checkpoint within 600 s"
            assert proc.poll() is None, ("the run ended before it could be killed:\n"
                                         + log.read_text()[-2000:])
            time.sleep(0.05)
        time.sleep(0.3)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert latest_checkpoint(logdir / "checkpoints").name == "iter_00001"
    assert main(["run", "--logdir", str(logdir), "--resume"]) == 0
    assert [r["iteration"] for r in read_metrics(logdir)] == [0, 1, 2, 3]
    straight = tmp_path / "straight"
    _write_tiny_yaml(cfg_path, straight)
    assert main(["run", "--config", str(cfg_path)]) == 0
    _assert_same_weights(logdir, straight)
    # and resuming the finished run says so
    assert main(["run", "--logdir", str(logdir), "--resume"]) == 0


WRITER = textwrap.dedent("""
    import os, sys
    from polish_dist.checkpoint import write_checkpoint
    root = sys.argv[1]
    blob = os.urandom(2_000_000)
    i = int(sys.argv[2])
    while True:
        i += 1
        write_checkpoint(root, i, {"a.bin": blob, "b.bin": blob[::-1], "i.txt": str(i).encode()})
""")


def test_a_kill_at_any_moment_leaves_the_previous_checkpoint_loadable(tmp_path):
    root = tmp_path / "ckpts"
    write_checkpoint(root, 0, {"i.txt": b"0"})
    last = 0
    rng = np.random.default_rng(0)
    for trial in range(8):
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(root), str(last)])
        time.sleep(0.3 + rng.uniform(0, 0.4))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        ckpt = latest_checkpoint(root)
        files = read_checkpoint(ckpt)  # complete and checksummed, never torn
        i = int(files["i.txt"])
        assert i >= last and ckpt.name == f"iter_{i:05d}"
        last = i
    assert last > 0


# ---------------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def finished_run(ray_local, tmp_path_factory):
    logdir = tmp_path_factory.mktemp("existing") / "run"
    train(tiny_config(logdir), display=False)
    return logdir


@pytest.fixture
def existing_run(finished_run):
    """A finished run whose files must stay untouched by every bad invocation."""
    snapshot = {p: (p.stat().st_mtime_ns, p.stat().st_size) for p in finished_run.rglob("*")}
    yield finished_run
    assert {p: (p.stat().st_mtime_ns, p.stat().st_size)
            for p in finished_run.rglob("*")} == snapshot


def _fails(capsys, argv, *needles):
    began = time.time()
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("polish-dist: error: "), err
    for needle in needles:
        assert needle in err[0], err[0]
    return time.time() - began


def _config_file(tmp_path, text: str) -> str:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    return str(path)


def test_invalid_yaml(existing_run, tmp_path, capsys):
    bad = _config_file(tmp_path, "algo: [unclosed\n")
    _fails(capsys, ["run", "--config", bad, "--logdir", str(existing_run)], "invalid YAML")


def test_unknown_key(existing_run, tmp_path, capsys):
    bad = _config_file(tmp_path, "search:\n  simulatons: 8\n")
    _fails(capsys, ["run", "--config", bad, "--logdir", str(existing_run)], "search.simulatons")


def test_wrong_type(existing_run, capsys):
    _fails(capsys, ["run", "--set", "search.simulations=many", "--logdir", str(existing_run)],
           "search.simulations", "'many'")


@pytest.mark.parametrize("override,needle", [
    ("algo.segment_length=0", "algo.segment_length = 0"),
    ("algo.segment_length=5000", "algo.segment_length = 5000"),
    ("run.workers=0", "run.workers = 0"),
    ("search.simulations=-1", "search.simulations = -1"),
    ("scheduling.segment_batch=0", "scheduling.segment_batch = 0"),
])
def test_impossible_values(existing_run, capsys, override, needle):
    _fails(capsys, ["run", "--set", override, "--logdir", str(existing_run)], needle)


def test_unknown_env_id(existing_run, tmp_path, capsys):
    _fails(capsys, ["run", "--set", "env.id=NoSuchEnv-v3", "--logdir", str(tmp_path / "new")],
           "NoSuchEnv-v3")
    assert not (tmp_path / "new").exists()


def _corrupt(existing_run, how):
    ckpt = latest_checkpoint(existing_run / "checkpoints")
    target = ckpt / "policy.zip"
    data = target.read_bytes()
    target.write_bytes(data[: len(data) // 2] if how == "truncate" else data[:-8] + b"garbage!")
    return ckpt


@pytest.mark.parametrize("how", ["truncate", "corrupt"])
def test_corrupt_or_truncated_checkpoint(ray_local, tmp_path, capsys, how):
    logdir = tmp_path / "run"
    train(tiny_config(logdir), display=False)
    ckpt = _corrupt(logdir, how)
    before = {p: p.stat().st_mtime_ns for p in logdir.rglob("*")}
    _fails(capsys, ["run", "--logdir", str(logdir), "--resume", "--iterations", "2"],
           "corrupt or truncated", "policy.zip")
    _fails(capsys, ["eval", str(ckpt)], "corrupt or truncated")
    assert {p: p.stat().st_mtime_ns for p in logdir.rglob("*")} == before


def test_checkpoint_of_another_env(existing_run, tmp_path, capsys):
    _fails(capsys, ["eval", str(existing_run), "--env", "Walker2d-v5"], "Hopper-v5",
           "Walker2d-v5")
    other = _config_file(tmp_path, "env:\n  id: Walker2d-v5\n")
    _fails(capsys, ["run", "--config", other, "--logdir", str(existing_run), "--resume"],
           "env.id")


def test_init_policy_that_is_not_sb3_ppo(tmp_path, capsys):
    import zipfile

    import gymnasium as gym
    from stable_baselines3 import SAC

    SAC("MlpPolicy", gym.make("Hopper-v5"), device="cpu", buffer_size=10).save(tmp_path / "sac")
    _fails(capsys, ["run", "--init", str(tmp_path / "sac.zip"), "--logdir", str(tmp_path / "a")],
           "sac.zip")
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as zf:
        zf.writestr("readme.txt", "not a model")
    _fails(capsys, ["run", "--init", str(tmp_path / "other.zip"), "--logdir",
                    str(tmp_path / "b")], "not an SB3 model")
    (tmp_path / "text.zip").write_text("plain text")
    _fails(capsys, ["run", "--init", str(tmp_path / "text.zip"), "--logdir",
                    str(tmp_path / "c")], "text.zip")


def test_address_of_a_missing_cluster_fails_within_seconds(tmp_path, capsys):
    if ray.is_initialized():
        ray.shutdown()  # connect() would reuse an initialised Ray
    try:
        took = _fails(capsys, ["run", "--address", "127.0.0.1:9", "--logdir",
                               str(tmp_path / "x")], "127.0.0.1:9")
        assert took < 15
        # the speedup benchmark's real mode joins a cluster the same way
        took = _fails(capsys, ["bench", "speedup", "--mode", "real", "--address", "127.0.0.1:9",
                               "--out", str(tmp_path / "bench")], "127.0.0.1:9")
        assert took < 15
    finally:
        ray.init(address="local", num_cpus=2, include_dashboard=False, namespace="polish-dist-tests",
                 configure_logging=False)


def test_logdir_holding_another_run(existing_run, capsys):
    _fails(capsys, ["run", "--logdir", str(existing_run)], "already holds a run")


def test_a_directory_a_live_process_runs_in_is_neither_resumed_nor_overwritten(finished_run,
                                                                               capsys):
    from polish_dist.run_dir import LOCK_FILE, RunLock, plan_run

    holder = subprocess.Popen(  # what a run still going does with its directory
        [sys.executable, "-c", "import sys, time; from polish_dist.run_dir import RunLock; "
         "RunLock(sys.argv[1]).acquire(); print('held', flush=True); time.sleep(300)",
         str(finished_run)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        files = {p: (p.stat().st_mtime_ns, p.stat().st_size) for p in finished_run.rglob("*")}
        for argv in (["run", "--logdir", str(finished_run), "--resume", "--iterations", "5"],
                     ["run", "--logdir", str(finished_run), "--overwrite"]):
            _fails(capsys, argv, "in use by a run still going", f"pid {holder.pid}")
        assert {p: (p.stat().st_mtime_ns, p.stat().st_size)
                for p in finished_run.rglob("*")} == files
        assert (finished_run / LOCK_FILE) in files
    finally:
        holder.kill()
        holder.wait()
    # the kernel let go when the holder died: a killed run leaves nothing to clear by hand
    RunLock(finished_run).acquire().release()
    assert plan_run(None, [f"run.logdir={finished_run}"], resume=True).resume_from is not None


# ---------------------------------------------------------------------- numerical faults
def test_nan_observation_stops_the_run_saying_where(ray_local, tmp_path, capsys):
    logdir = tmp_path / "nan"
    rc = main(["run", "--set", "env.id=polish_dist.testing:FaultyHopper-v0",
               "--set", "env.kwargs={nan_obs_after_time: 0.05}", "--set", "env.max_episode_steps=40",
               "--set", "algo.iterations=1", "--set", "eval.episodes=1", "--set",
               "search.num_actions=4", "--logdir", str(logdir)])
    err = capsys.readouterr().err
    assert rc == 2
    assert "non-finite observation" in err and "FaultyHopper" in err
    assert latest_checkpoint(logdir / "checkpoints") is None  # nothing published or saved


def test_nan_reward_in_the_search_stops_the_run(ray_local, tmp_path, capsys):
    rc = main(["run", "--set", "env.id=polish_dist.testing:FaultyHopper-v0",
               "--set", "env.kwargs={nan_reward_after_time: 0.05}",
               "--set", "env.max_episode_steps=40", "--set", "algo.iterations=1",
               "--logdir", str(tmp_path / "nanr")])
    assert rc == 2
    assert "non-finite reward" in capsys.readouterr().err


def test_resume_and_eval_fall_back_to_the_newest_intact_checkpoint(ray_local, tmp_path, capsys):
    from polish_dist.cli import main

    logdir = tmp_path / "run"
    train(tiny_config(logdir, **{"algo.iterations": 2}), display=False)
    damaged = _corrupt(logdir, "truncate")
    assert damaged.name == "iter_00002"
    damaged_bytes = {p: p.read_bytes() for p in damaged.iterdir()}
    capsys.readouterr()
    assert main(["eval", str(logdir), "--episodes", "1"]) == 0
    out = capsys.readouterr().out
    assert "iter_00001" in out and "skipped iter_00002" in out and "truncated" in out
    assert main(["run", "--logdir", str(logdir), "--resume", "--iterations", "3"]) == 0
    out = capsys.readouterr().out
    assert "skipped the damaged checkpoint" in out and "iter_00002" in out
    assert "resuming from iteration 2" in out  # iteration 1's checkpoint + 1
    assert (logdir / "checkpoints" / "iter_00003").is_dir()
    # the damaged checkpoint is kept, byte for byte, out of the way of the resumed run's own
    kept = logdir / "checkpoints" / "damaged" / "iter_00002"
    assert {p.name: p.read_bytes() for p in kept.iterdir()} == {
        p.name: b for p, b in damaged_bytes.items()}


def test_resume_with_every_checkpoint_damaged_is_refused_in_one_line(ray_local, tmp_path,
                                                                     capsys):
    logdir = tmp_path / "run"
    train(tiny_config(logdir, **{"algo.iterations": 2}), display=False)
    for ckpt in (logdir / "checkpoints").glob("iter_*"):
        (ckpt / "policy.zip").write_bytes(b"x")
    _fails(capsys, ["run", "--logdir", str(logdir), "--resume", "--iterations", "3"],
           "no intact checkpoint", "skipped iter_00002", "skipped iter_00001")


@pytest.mark.parametrize("where,needle", [("/proc/polish-run", "can't be made (in /proc)"),
                                          ("FILE/run", "is a file")])
def test_a_log_directory_that_cannot_be_made_is_refused_in_one_line(tmp_path, capsys, where,
                                                                     needle):
    (tmp_path / "FILE").write_text("not a directory")
    where = where.replace("FILE", str(tmp_path / "FILE"))
    took = _fails(capsys, ["run", "--config", "configs/smoke.yaml", "--logdir", where],
                  where, needle)
    assert took < 30  # refused before Ray starts


def test_a_log_directory_that_cannot_be_written_is_refused(tmp_path, capsys, monkeypatch):
    import tempfile

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    logdir = tmp_path / "run"
    logdir.mkdir()
    monkeypatch.setattr(tempfile, "mkstemp", refuse)  # what a read-only directory answers
    _fails(capsys, ["run", "--config", "configs/smoke.yaml", "--logdir", str(logdir)],
           "can't be written", "Permission denied")
