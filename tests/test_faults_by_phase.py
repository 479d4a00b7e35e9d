"""A process of every role killed at every moment of a run: each run must finish with the
undisturbed run's weights, bit for bit. The moments are the run's own hooks
(``callbacks.PHASES``), not timings: a kill lands at the start of its phase, before (or, for
"search" and "fetch", right after) that phase's first call goes out."""

import os
import signal

import pytest

from polish_dist import train
from polish_dist.checkpoint import latest_checkpoint
from polish_dist.distributed.callbacks import PHASES, ROLES, Callback
from polish_dist.testing import KillAtPhase, RandomKills


from conftest import assert_same_weights as _assert_same_weights, tiny_config


class _Phases(Callback):
    def __init__(self):
        self.seen = []

    def on_phase(self, driver, phase, iteration):
        self.seen.append((iteration, phase))


@pytest.fixture(scope="module")
def undisturbed(ray_local, tmp_path_factory):
    """The same run with no fault (two iterations), and the phases it went through."""
    root = tmp_path_factory.mktemp("undisturbed")
    phases = _Phases()
    run = train(tiny_config(root / "run", **{"algo.iterations": 2}), display=False,
                callbacks=[phases])
    return {2: run, "phases": phases.seen}


def test_the_hooks_come_in_the_order_of_the_phases(undisturbed):
    each = [p for p in PHASES if p not in ("start-up", "warm-up")]
    assert undisturbed["phases"] == ([(1, "start-up"), (1, "warm-up")] + [(1, p) for p in each]
                                     + [(2, p) for p in each])


@pytest.mark.slow
@pytest.mark.parametrize("phase", PHASES)
def test_a_process_of_every_role_killed_at_the_start_of_each_phase(ray_local, undisturbed,
                                                                   tmp_path, phase, capfd):
    # one MCTS worker, the rollout worker and the learner, all at once, in iteration 1 of 2
    killer = KillAtPhase(ROLES, phase, iteration=1)
    run = train(tiny_config(tmp_path / "run", **{"algo.iterations": 2}), display=False,
                callbacks=[killer])
    assert [(p, role) for p, _, role, _, _ in killer.fired] == [(phase, r) for r in ROLES]
    assert run.finished and run.final["iteration"] == 2
    _assert_same_weights(run.logdir, undisturbed[2].logdir)
    # Ray's notices about the dead workers went to the run's ray.log, not among its lines
    out, err = capfd.readouterr()
    assert "(raylet)" not in out + err and "A worker died" not in out + err
    if phase != "start-up":  # (killed through Ray then: no notice of an unexpected death)
        assert "A worker died" in (run.logdir / "ray.log").read_text()
    if phase == "search":  # the busy worker's calls were lost and run again, each once
        row, ref = run.history[1], undisturbed[2].history[1]
        assert row["search/retries"] >= 1
        assert row["train/dataset_size"] == ref["train/dataset_size"]


@pytest.mark.slow
def test_every_role_killed_as_a_resumed_run_starts_and_in_its_first_iteration(
        ray_local, undisturbed, tmp_path, capfd):
    """The resumed learner starts from the run directory's checkpoint (not from constructor
    arguments Ray may lose), so it can be restarted: while it is constructed, and again in
    the resumed run's first training."""
    logdir = tmp_path / "run"
    train(tiny_config(logdir, **{"algo.iterations": 1}), display=False)
    capfd.readouterr()
    killers = [KillAtPhase(ROLES, "start-up"), KillAtPhase(ROLES, "train", iteration=2)]
    run = train(tiny_config(logdir, **{"algo.iterations": 2}), resume=True, display=False,
                callbacks=killers)
    assert [len(k.fired) for k in killers] == [len(ROLES)] * 2
    assert run.final["iteration"] == 2
    _assert_same_weights(run.logdir, undisturbed[2].logdir)
    out, err = capfd.readouterr()
    assert "constructor arguments in the object store" not in out + err
    assert "(raylet)" not in out + err


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0])  # more: polish-dist bench faults --random N
def test_kills_at_random_moments(ray_local, undisturbed, tmp_path, seed):
    killer = RandomKills(seed, iterations=2, kills=3)
    run = train(tiny_config(tmp_path / "run", **{"algo.iterations": 2}), display=False,
                callbacks=[killer])
    assert killer.fired, killer.plan  # (a drawn evaluation or validation always runs here)
    assert run.final["iteration"] == 2
    _assert_same_weights(run.logdir, undisturbed[2].logdir)


def test_a_kill_hook_refuses_unknown_roles_and_phases():
    with pytest.raises(ValueError, match="'trainer'"):
        KillAtPhase("trainer", "train")
    with pytest.raises(ValueError, match="'sleep'"):
        KillAtPhase("learner", "sleep")


class _StopLearner(Callback):
    """SIGSTOPs the learner as training starts (a hung process, not a dead one); from the
    run's start, the learner's calls may take ``timeout_s`` (the run's start-up keeps the
    config's longer fault_tolerance.call_timeout_s: on a loaded machine the actors of the
    test before may still be giving their CPUs back)."""

    def __init__(self, timeout_s: float):
        self.timeout_s = timeout_s

    def on_start(self, driver):
        import ray

        self.pid = ray.get(driver.learner.actor.pid.remote(), timeout=120)
        driver.learner.group.call_timeout_s = self.timeout_s

    def on_phase(self, driver, phase, iteration):
        if phase == "train":
            os.kill(self.pid, signal.SIGSTOP)


@pytest.mark.slow
def test_a_hung_learner_stops_the_run_after_the_call_timeout_in_one_line(ray_local, tmp_path):
    from polish_dist.errors import PolishError

    stopper = _StopLearner(timeout_s=8.0)
    cfg = tiny_config(tmp_path / "run", **{"fault_tolerance.call_timeout_s": 300.0})
    try:
        with pytest.raises(PolishError, match="training in iteration 1: no answer within "
                           "fault_tolerance.call_timeout_s = 8s"):
            train(cfg, display=False, callbacks=[stopper])
    finally:
        if hasattr(stopper, "pid"):
            os.kill(stopper.pid, signal.SIGKILL)  # (the stopped process would linger)
    assert latest_checkpoint(tmp_path / "run" / "checkpoints") is None  # nothing half-made
