"""The distributed loop end to end, on the session's local Ray instance (2 CPUs)."""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from stable_baselines3 import PPO
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from polish_dist import PolishError, train
from polish_dist.checkpoint import latest_checkpoint, read_checkpoint
from polish_dist.cli import main
from polish_dist.metrics import read_metrics

SCALARS = ["eval/return_mean", "eval/return_std", "rollout/return_mean",
           "search/improvement_mean", "search/kl_mean", "train/loss", "train/policy_loss",
           "train/value_loss", "train/kl", "train/dataset_size", "time/rollout_s",
           "time/search_s", "time/train_s", "time/broadcast_s", "time/iteration_s",
           "time/segment_mean_s", "time/segment_max_s", "time/ray_overhead_share"]


def _weights(run_dir):
    import io

    import torch

    files = read_checkpoint(latest_checkpoint(run_dir / "checkpoints"))
    if "learner.pt" not in files:  # (the residual learner's state is its published actor)
        from polish_dist.algorithm.policy import Policy

        return Policy.from_bytes(files["policy.zip"]).get_weights()
    return torch.load(io.BytesIO(files["learner.pt"]), weights_only=False)["weights"]


def _write_config(tmp_path, cfg):
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(cfg.to_dict()))
    return path


@pytest.mark.slow
def test_cli_run_logs_checkpoints_and_resumes(ray_local, tiny, tmp_path, capsys):
    cfg = tiny("cli", **{"algo.iterations": 2})
    path = _write_config(tmp_path, cfg)
    logdir = tmp_path / "cli"
    assert main(["run", "--config", str(path), "--workers", "2", "--logdir", str(logdir)]) == 0
    out = capsys.readouterr().out
    assert "iter 2/2" in out and "final:" in out
    # what the run is, where it writes, and every return with its horizon
    assert "POLISH on Hopper-v5: T = 40 steps, t = 8" in out and "a new run" in out
    assert f"tensorboard --logdir {logdir}" in out
    assert "eval" in out and "(T=40)" in out and "episodes of T = 40 steps" in out

    # TensorBoard scalars, per iteration
    events = EventAccumulator(str(logdir))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    missing = [s for s in SCALARS if s not in tags]
    assert not missing, missing
    assert [e.step for e in events.Scalars("train/loss")] == [1, 2]
    assert "segments/seconds" in events.Tags()["histograms"]

    # A checkpoint per iteration, the latest easy to find, loadable by SB3
    ckpt = latest_checkpoint(logdir / "checkpoints")
    assert ckpt.name == "iter_00002"
    assert (logdir / "checkpoints" / "iter_00001").is_dir()
    model = PPO.load(ckpt / "policy.zip", device="cpu")
    action, _ = model.predict(np.zeros(11), deterministic=True)
    assert action.shape == (3,)

    # eval prints mean and std, which checkpoint and which horizon (the run's own T by default)
    assert main(["eval", str(logdir), "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert "±" in out and f"checkpoint {ckpt}" in out and "T = 40 steps" in out
    assert main(["eval", str(logdir), "--episodes", "1", "--max-episode-steps", "7"]) == 0
    assert "T = 7 steps" in capsys.readouterr().out

    # --resume continues from the checkpoint
    assert main(["run", "--config", str(path), "--logdir", str(logdir), "--resume",
                 "--iterations", "3"]) == 0
    assert "resuming from iteration 3" in capsys.readouterr().out
    rows = read_metrics(logdir)
    assert [r["iteration"] for r in rows] == [0, 1, 2, 3]
    assert latest_checkpoint(logdir / "checkpoints").name == "iter_00003"
    # and a resumed finished run says so
    assert main(["run", "--config", str(path), "--logdir", str(logdir), "--resume",
                 "--iterations", "3"]) == 0
    assert "already finished" in capsys.readouterr().out


def test_a_call_puts_all_its_segments_data_in_one_object(ray_local, tiny):
    # At t = 1 an object per segment cost Ray more than the search: a call carrying several
    # segments returns their summaries and one object with their results, item by item.
    import ray

    from polish_dist.algorithm.envs import make_env
    from polish_dist.algorithm.learning.learner import run_policy
    from polish_dist.algorithm.rollout import rollout
    from polish_dist.distributed.pool import SearchPool, SegmentTask

    cfg = tiny("pool", **{"scheduling.segment_batch": 4})
    env = make_env(cfg.env)
    policy = run_policy(cfg.policy, env, cfg.run.seed)
    starts = rollout(env, policy.numpy(), 1, seed=0).starts[:12]
    tasks = [SegmentTask((0, 0, i), s, seed=i) for i, s in enumerate(starts)]
    with SearchPool(cfg) as pool:
        outcomes, _ = pool.search(pool.put(policy.to_weights(0)), tasks, 2)
        calls = pool.pipeline.scheduler.stats.calls
        assert [o.key for o in outcomes] == [t.key for t in tasks]
        assert calls < len(tasks)
        assert len({o.data.ref for o in outcomes}) == calls
        for o in outcomes:
            segment = ray.get(o.data.ref)[o.data.index]
            assert segment.key == o.key and len(segment) == o.summary.steps == 2
            assert segment.search_return == o.summary.search_return


@pytest.mark.slow
def test_resume_ends_with_the_weights_of_an_uninterrupted_run(ray_local, tiny):
    straight = train(tiny("straight", **{"algo.iterations": 3}), display=False)
    first = train(tiny("split", **{"algo.iterations": 2}), display=False)
    resumed = train(tiny("split", **{"algo.iterations": 3}), resume=True, display=False)
    assert resumed.final["iteration"] == 3
    wa, wb = _weights(straight.logdir), _weights(resumed.logdir)
    for key in wa:
        np.testing.assert_array_equal(wa[key], wb[key])
    assert first.finished


def test_a_run_records_its_software_and_a_resume_under_other_software_says_so(
        ray_local, tiny, tmp_path, capsys):
    import re
    from importlib import metadata

    import mujoco

    cfg = tiny("software", **{"algo.iterations": 1})
    path = _write_config(tmp_path, cfg)
    logdir = tmp_path / "software"
    assert main(["run", "--config", str(path), "--logdir", str(logdir)]) == 0
    capsys.readouterr()
    run = json.loads((logdir / "run.json").read_text())
    packages = run["software"]["packages"]
    assert packages["mujoco"] == mujoco.__version__
    assert packages["torch"] == metadata.version("torch")
    assert packages["numpy"] == np.__version__
    commit, tree = run["software"]["git_commit"], run["software"]["source_tree"]
    assert commit is None or re.fullmatch(r"[0-9a-f]{40}", commit), commit
    assert (tree is None) == (commit is None)
    assert tree is None or re.fullmatch(r"[0-9a-f]{40}(\+dirty-[0-9a-f]{12})?", tree), tree

    # the same software: the resume adds nothing to run.json
    assert main(["run", "--config", str(path), "--logdir", str(logdir), "--resume",
                 "--iterations", "2"]) == 0
    assert "other software" not in capsys.readouterr().out
    assert "resumes" not in json.loads((logdir / "run.json").read_text())
    # a run begun under another numpy: the resume says so and records what it ran under
    run["software"]["packages"]["numpy"] = "0.0"
    (logdir / "run.json").write_text(json.dumps(run))
    assert main(["run", "--config", str(path), "--logdir", str(logdir), "--resume",
                 "--iterations", "3"]) == 0
    out = capsys.readouterr().out
    assert f"under other software than the run so far (numpy 0.0 -> {np.__version__})" in out
    resumes = json.loads((logdir / "run.json").read_text())["resumes"]
    assert len(resumes) == 1 and resumes[0]["iteration"] == 3
    assert resumes[0]["changed"] == [f"numpy 0.0 -> {np.__version__}"]
    assert resumes[0]["software"]["packages"]["numpy"] == np.__version__


def test_two_different_edits_of_the_package_are_two_different_sources(tmp_path):
    import subprocess

    from polish_dist.provenance import _git_source

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), "-c", "user.name=t", "-c", "user.email=t@t",
                        *args], check=True, capture_output=True)

    (tmp_path / "polish_dist").mkdir()
    module = tmp_path / "polish_dist" / "search.py"
    module.write_text("K = 8\n")
    git("init", "-q")
    git("add", ".")
    git("commit", "-q", "-m", "first")
    commit, clean = _git_source(tmp_path)
    assert len(commit) == 40 and len(clean) == 40
    (tmp_path / "README.md").write_text("docs only\n")  # outside the package: the same source
    assert _git_source(tmp_path)[1] == clean
    module.write_text("K = 16\n")
    first = _git_source(tmp_path)[1]
    module.write_text("K = 32\n")
    second = _git_source(tmp_path)[1]
    assert first.startswith(clean + "+dirty-") and second.startswith(clean + "+dirty-")
    assert first != second
    assert _git_source(tmp_path)[1] == second  # (the same edit, the same name)
    (tmp_path / "polish_dist" / "extra.py").write_text("x = 1\n")  # new, not yet added
    assert _git_source(tmp_path)[1] not in (clean, second)
    module.write_text("K = 8\n")
    (tmp_path / "polish_dist" / "extra.py").unlink()
    assert _git_source(tmp_path)[1] == clean


def test_run_refuses_a_logdir_holding_another_run(ray_local, tiny):
    cfg = tiny("taken")
    train(cfg, display=False)
    logdir = Path(cfg.run.logdir)
    before = {p: p.stat().st_mtime_ns for p in logdir.rglob("*")}
    with pytest.raises(PolishError, match="already holds a run"):
        train(cfg, display=False)
    assert {p: p.stat().st_mtime_ns for p in logdir.rglob("*")} == before


def test_a_run_holds_its_directory_until_it_ends(ray_local, tiny):
    import os

    from polish_dist.distributed.callbacks import Callback
    from polish_dist.run_dir import RunLock, plan_run

    cfg = tiny("held")
    refusals = []

    class ResumeWhileRunning(Callback):  # a second `--resume` typed while the run still goes
        def on_iteration_end(self, driver, iteration, row):
            with pytest.raises(PolishError, match="in use by a run still going") as refused:
                plan_run(cfg, resume=True)
            refusals.append(str(refused.value))

    train(cfg, display=False, callbacks=[ResumeWhileRunning()])
    assert len(refusals) == 1 and f"pid {os.getpid()}" in refusals[0]
    RunLock(Path(cfg.run.logdir)).acquire().release()  # let go once the run ended
    assert plan_run(cfg, resume=True).start_iteration == 2


def test_metrics_jsonl_has_one_line_per_iteration(ray_local, tiny):
    result = train(tiny("jsonl", **{"algo.iterations": 2}), display=False)
    rows = read_metrics(result.logdir)
    assert [r["iteration"] for r in rows] == [0, 1, 2]
    assert rows[-1]["search/segments"] >= 2
    assert json.loads((result.logdir / "run.json").read_text())["env"] == "Hopper-v5"
    # every name metric_keys says a run writes is in every iteration's line
    from polish_dist import metric_keys as mk

    for r in rows[1:]:
        assert not mk.RUN_KEYS - set(r), sorted(mk.RUN_KEYS - set(r))


def test_only_the_newest_and_the_best_checkpoints_are_kept(ray_local, tiny):
    from polish_dist.checkpoint import best_checkpoint, list_checkpoints

    result = train(tiny("keep", **{"algo.iterations": 4, "run.keep_checkpoints": 1}),
                   display=False)
    root = result.logdir / "checkpoints"
    history = read_metrics(result.logdir)
    best = max((r for r in history if r["iteration"] >= 1),
               key=lambda r: (r["eval/return_mean"], r["iteration"]))["iteration"]
    kept = {p.name for p in list_checkpoints(root)}
    assert kept == {"iter_00004", f"iter_{best:05d}"}
    assert best_checkpoint(root).name == f"iter_{best:05d}"
    assert latest_checkpoint(root).name == "iter_00004"


# Each way of running the same config must give the weights and numbers of Algorithm 1 in one
# process (polish_dist/reference.py, the oracle): how many workers search, whether rollouts and
# search overlap, how segments are batched into calls, how start states are streamed. Each
# case: (overrides, a check of the run's own numbers that shows the variant really happened).
EQUALS_REFERENCE = {
    "2 workers": ({}, None),
    "1 worker": ({"run.workers": 1}, None),
    "4 workers": ({"run.workers": 4}, None),
    "unpipelined": ({"scheduling.pipeline": False}, None),
    # t = 2: many short segments; unpipelined, so the queue is full when they are dispatched
    "one segment a call": ({"algo.segment_length": 2, "scheduling.pipeline": False,
                            "scheduling.segment_batch": 1},
                           lambda r: r["search/calls"] == r["search/segments"]),
    "four segments a call": ({"algo.segment_length": 2, "scheduling.pipeline": False,
                              "scheduling.segment_batch": 4},
                             lambda r: r["search/calls"] < r["search/segments"]),
    # t = 1 and everything after s_0 held back for the end of the rollout: start states in
    # groups (more segments than the 2 rollouts' s_0: some rollout streamed a group)
    "start states grouped": ({"algo.segment_length": 1, "scheduling.stream_interval_s": 10.0},
                             lambda r: r["search/segments"] > 2),
    # the residual learner on targets equal to the policy: its fit keeps the policy in use,
    # which the driver, like the reference loop, does not validate
    "unchanged, not validated": ({"train.learner": "residual", "train.target_scale": 0.0,
                                  "train.residual_members": 2, "train.residual_epochs": 5,
                                  "train.value_data": "search"},
                                 lambda r: r["train/unchanged"] == 1.0
                                 and r["env_steps/validation"] == 0),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(EQUALS_REFERENCE))
def test_the_distributed_run_equals_the_ray_free_reference_loop(ray_local, tiny, case):
    from polish_dist.reference import run_reference

    overrides, shows = EQUALS_REFERENCE[case]
    cfg = tiny(case.replace(" ", "_"), **{"algo.iterations": 2, "train.value_data": "both",
                                          "search.sample_std": 0.3, "validation.episodes": 2,
                                          **overrides})
    result = train(cfg, display=False)
    reference = run_reference(cfg)
    ours = _weights(result.logdir)
    theirs = reference.learner.policy.get_weights()
    for key in theirs:
        np.testing.assert_array_equal(ours[key], theirs[key], err_msg=key)
    for key in ("eval/return_mean", "validation/return_mean", "validation/incumbent_mean",
                "train/accepted", "train/target_shift", "train/dataset_size",
                "search/segments", "search/return_mean", "env_steps/real_total",
                "env_steps/search_total", "env_steps/validation", "train/unchanged"):
        assert [r.get(key) for r in result.history] == \
            [r.get(key) for r in reference.history], key
    assert (result.history[-1]["env_steps/validation"] > 0) != \
        bool(result.history[-1]["train/unchanged"])
    assert shows is None or shows(result.final), result.final
