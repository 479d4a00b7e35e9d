"""The baseline and figure commands end to end, on budgets of seconds."""

import csv
import json
import shutil

import pytest
import yaml

from polish_dist.cli import main
from polish_dist.config import load_config
from polish_dist.studies.figure2 import Figure2Spec, method_config, polish_shift, ppo_differences
from polish_dist.algorithm.policy import Policy
from polish_dist.errors import PolishError


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    out = tmp_path_factory.mktemp("pretrain")
    assert main(["pretrain", "--env", "Hopper-v5", "--out", str(out), "--iterations", "2",
                 "--n-steps", "256", "--max-episode-steps", "50"]) == 0
    return out / "ppo.zip"


def test_pretrain_writes_a_policy_with_its_normalisation(pretrained):
    assert pretrained.is_file()
    assert (pretrained.parent / "ppo_vecnormalize.pkl").is_file()
    assert any((pretrained.parent / "tb").rglob("events.out.tfevents.*"))
    policy = Policy.load_sb3(pretrained)
    assert policy.obs_norm is not None
    assert policy.reward_scale != 1.0  # reward normalisation carried into the value's units


def test_pretrain_refuses_an_out_that_holds_a_policy(pretrained, capsys):
    before = pretrained.read_bytes()
    assert main(["pretrain", "--env", "Hopper-v5", "--out", str(pretrained.parent),
                 "--iterations", "1", "--n-steps", "64"]) != 0
    assert "already holds ppo.zip" in capsys.readouterr().err
    assert pretrained.read_bytes() == before


def test_pretrain_with_the_zoo_tuned_set_trains_with_its_hyperparameters(tmp_path, capsys):
    from stable_baselines3 import PPO

    from polish_dist.studies.ppo import ZOO_TUNED

    out = tmp_path / "ant"
    assert main(["pretrain", "--env", "Ant-v5", "--out", str(out), "--iterations", "2",
                 "--hyperparams", "zoo-tuned", "--max-episode-steps", "50"]) == 0
    record = json.loads((out / "pretrain.json").read_text())
    assert record["timesteps"] == 2 * ZOO_TUNED["Ant-v5"]["n_steps"] == 1024
    assert record["ppo_kwargs"] == ZOO_TUNED["Ant-v5"]
    model = PPO.load(out / "ppo.zip", device="cpu")
    assert (model.gamma, model.gae_lambda, model.batch_size) == (0.98, 0.8, 32)
    assert Policy.load_sb3(out / "ppo.zip").obs_norm is not None
    # a set the zoo has no tuned entry for is a one-line error, before any training
    assert main(["pretrain", "--env", "Hopper-v5", "--out", str(tmp_path / "h"),
                 "--hyperparams", "zoo-tuned"]) != 0
    assert "no tuned set for 'Hopper-v5'" in capsys.readouterr().err
    assert not (tmp_path / "h" / "ppo.zip").exists()


def test_an_interrupted_pretraining_resumes_where_it_was_saved(tmp_path, monkeypatch):
    from stable_baselines3 import PPO

    from polish_dist.errors import PolishError
    from polish_dist.studies import ppo

    saves = []
    real_save = ppo.PretrainCheckpoint.save

    def save_then_die(self):
        real_save(self)
        saves.append(self.num_timesteps)
        if len(saves) == 2:
            raise KeyboardInterrupt  # the session ends mid-run

    monkeypatch.setattr(ppo.PretrainCheckpoint, "save", save_then_die)
    run = dict(iterations=4, n_steps=64, max_episode_steps=50, save_every_s=0.0)
    with pytest.raises(KeyboardInterrupt):
        ppo.pretrain("Hopper-v5", tmp_path, **run)
    assert saves == [64, 128] and not (tmp_path / "ppo.zip").exists()
    progress = json.loads((tmp_path / "resume" / "progress.json").read_text())
    assert progress["timesteps"] == 128
    with pytest.raises(PolishError, match="other settings \\(iterations\\)"):
        ppo.pretrain("Hopper-v5", tmp_path, **{**run, "iterations": 5})
    monkeypatch.setattr(ppo.PretrainCheckpoint, "save", real_save)
    ppo.pretrain("Hopper-v5", tmp_path, **run)
    record = json.loads((tmp_path / "pretrain.json").read_text())
    assert record["resumed_at"] == [128] and record["timesteps"] == 256
    assert PPO.load(tmp_path / "ppo.zip", device="cpu").num_timesteps == 256
    assert not (tmp_path / "resume").exists()
    assert Policy.load_sb3(tmp_path / "ppo.zip").obs_norm is not None


def test_ppo_evaluates_by_training_time_under_a_wall_clock_budget():
    from polish_dist.metrics import Display
    from polish_dist.studies.ppo import ProgressCallback

    def due(cb, clock):
        out = []
        for t in clock:
            cb.train_seconds = lambda t=t: t
            cb.updates += 1
            out.append(cb._eval_due())
        return out

    # once per 5 s of training, at the first update past each multiple (a long update that
    # spans several multiples gives one evaluation, not a burst)
    by_time = ProgressCallback(10**6, Display(), lambda m: (0.0, 0.0), eval_every_s=5.0)
    assert due(by_time, [1, 4.9, 5.2, 7, 11, 30, 31, 35.5]) == [False, False, True, False, True,
                                                                True, False, True]
    by_updates = ProgressCallback(10**6, Display(), lambda m: (0.0, 0.0), eval_every=3)
    assert due(by_updates, [1, 2, 3, 4, 5, 6]) == [False, False, True, False, False, True]


def _tiny_base(tmp_path):
    cfg = {"env": {"id": "Hopper-v5", "max_episode_steps": 30},
           "algo": {"iterations": 2, "segment_length": 8, "rollouts": 1},
           "search": {"num_actions": 4, "simulations": 2},
           "train": {"epochs": 1, "batch_size": 64}, "eval": {"episodes": 1},
           "run": {"workers": 2}}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _read(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_figure2_refuses_a_request_that_runs_nothing(tmp_path, capsys):
    # the controls run the first --baseline-seeds of --seeds: with 0 and no polish, nothing
    assert main(["figure", "2", "--env", "Hopper-v5", "--init", "policies/Hopper-v5/ppo.zip",
                 "--seeds", "0", "--baseline-seeds", "0", "--methods", "noise", "flip",
                 "--out", str(tmp_path / "fig2")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--baseline-seeds 0 runs nothing" in err[0], err
    assert not (tmp_path / "fig2").exists()


def test_the_flip_control_reverses_the_configured_step(tmp_path):
    # a longer step (target_scale 4) is POLISH's; its sign-flip control takes the same -4
    spec = Figure2Spec(envs=["Hopper-v5"], inits={"Hopper-v5": "policies/Hopper-v5/ppo.zip"},
                       out=tmp_path, seeds=[0], configs={"Hopper-v5": None},
                       overrides=["train.target_scale=4"])
    assert method_config(spec, "Hopper-v5", "polish", 0).train.target_scale == 4.0
    flip = method_config(spec, "Hopper-v5", "flip", 1)
    assert flip.train.target_scale == -4.0 and flip.run.seed == 1
    assert flip.run.logdir == str(tmp_path / "Hopper-v5" / "flip" / "seed_1")


def test_a_finished_ppo_run_is_the_one_asked_for_only_with_the_same_settings():
    # what a finished run's run.json records against what the figure would run now; runs
    # recorded before a setting existed ran its default (no confirmation, no hyperparameters)
    gate = {"episodes": 20, "seed": 2000000, "z": 1.0, "every": 1, "confirm": 0}
    asked = {"env": "Hopper-v5", "n_envs": 1, "timesteps_budget": 5000, "ppo_kwargs": {},
             "gate": gate}
    legacy = {"env": "Hopper-v5", "n_envs": 1, "timesteps_budget": 5000, "ppo_kwargs": None,
              "gate": {"episodes": 20, "seed": 2000000, "z": 1.0, "every": 1, "checks": 15,
                       "kept": 4}, "finished": True}
    assert ppo_differences(legacy, asked) == []
    assert ppo_differences(legacy, {**asked, "gate": {**gate, "confirm": 20}}) == [
        ("gate", {**gate, "confirm": 0}, {**gate, "confirm": 20})]
    assert ppo_differences(legacy, {**asked, "timesteps_budget": 6000}) == [
        ("timesteps_budget", 5000, 6000)]
    assert ppo_differences({**legacy, "gate": None}, asked)[0][0] == "gate"
    # the seed, episode length and evaluation, recorded since: compared where recorded
    evaluation = {"episodes": 30, "seed": 1000000}
    now = {**asked, "seed": 2, "max_episode_steps": 1000, "eval": evaluation}
    assert ppo_differences(legacy, now) == []
    recorded = {**legacy, "seed": 2, "max_episode_steps": 1000, "eval": evaluation}
    assert ppo_differences(recorded, now) == []
    assert ppo_differences({**recorded, "eval": {**evaluation, "episodes": 10}}, now) == [
        ("eval", {**evaluation, "episodes": 10}, evaluation)]
    assert ppo_differences({**recorded, "max_episode_steps": 200}, now) == [
        ("max_episode_steps", 200, 1000)]


def test_the_noise_control_asks_for_the_step_polish_took(tmp_path):
    """The noise's size is the shift POLISH trained on (with targets x4: four times the
    search's own); a run from before that was logged trained on the search's."""
    rows = [{"iteration": 0}] + [{"iteration": i, "train/target_shift": 0.3 * i,
                                  "train/trained_shift": 1.2 * i} for i in (1, 2)]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert polish_shift(tmp_path) == pytest.approx(1.8)
    for r in rows:
        r.pop("train/trained_shift", None)
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert polish_shift(tmp_path) == pytest.approx(0.45)


def test_daggers_controls_label_every_state_and_take_daggers_step(tmp_path):
    """DAgger's noise control is DAgger's loop (t = 1, aggregated, no guard) with no search and
    noise the size of the same seed's DAgger shift, not POLISH's; its flip negates the step."""
    spec = Figure2Spec(envs=["Hopper-v5"], inits={"Hopper-v5": "policies/Hopper-v5/ppo.zip"},
                       out=tmp_path, seeds=[0], configs={"Hopper-v5": None},
                       overrides=["train.target_scale=4", "search.num_actions=128"])
    run = tmp_path / "Hopper-v5" / "dagger" / "seed_2"
    run.mkdir(parents=True)
    rows = [{"iteration": i, "train/target_shift": 0.1, "train/trained_shift": 0.4 * i}
            for i in (1, 2)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    dagger = method_config(spec, "Hopper-v5", "dagger", 2)
    noise = method_config(spec, "Hopper-v5", "dagger_noise", 2)
    flip = method_config(spec, "Hopper-v5", "dagger_flip", 2)
    for c in (noise, flip):
        assert (c.algo.segment_length, c.algo.aggregate, c.search.guard) == \
            (dagger.algo.segment_length, dagger.algo.aggregate, dagger.search.guard) == \
            (1, True, "none")
    assert noise.train.target_noise == pytest.approx(0.6)
    assert (noise.search.num_actions, noise.search.simulations) == (1, 0)
    assert flip.search.num_actions == 128 and flip.train.target_scale == -4.0
    assert flip.run.logdir == str(tmp_path / "Hopper-v5" / "dagger_flip" / "seed_2")
    with pytest.raises(PolishError, match="dagger"):  # no DAgger run of seed 0 to size it
        method_config(spec, "Hopper-v5", "dagger_noise", 0)


def test_polish_segment_sweep_changes_only_the_segment_length(tmp_path, capsys):
    spec = Figure2Spec(envs=["Hopper-v5"], inits={"Hopper-v5": "policies/Hopper-v5/ppo.zip"},
                       out=tmp_path, seeds=[0], configs={"Hopper-v5": None},
                       overrides=["search.guard=none", "algo.segment_length=2"])
    polish = method_config(spec, "Hopper-v5", "polish", 1)
    for t in (4, 8, 16):
        c = method_config(spec, "Hopper-v5", f"polish_t{t}", 1)
        assert c.algo.segment_length == t and polish.algo.segment_length == 32
        assert c.replace(**{"algo.segment_length": 32, "run.logdir": polish.run.logdir}) == polish
        assert c.search.guard == "none"  # the config's guard, not the method's
        assert c.run.logdir == str(tmp_path / "Hopper-v5" / f"polish_t{t}" / "seed_1")
    assert main(["figure", "2", "--env", "Hopper-v5", "--methods", "polish_t8", "--out",
                 str(tmp_path), "--reuse-only"]) != 0
    assert "no finished run" in capsys.readouterr().err  # a known method, no finished run


def test_each_segment_lengths_controls_take_its_segments_and_its_step(tmp_path, capsys):
    """polish_t4_noise is POLISH t = 4 with no search and noise the size of the same seed's
    polish_t4 shift; polish_t4_flip is polish_t4 with the step negated; the figure compares
    polish_t4 with both."""
    from polish_dist.studies.figure2 import LABELS, SEGMENT_SWEEP
    from polish_dist.studies.stats import subject

    spec = Figure2Spec(envs=["Hopper-v5"], inits={"Hopper-v5": "policies/Hopper-v5/ppo.zip"},
                       out=tmp_path, seeds=[0], configs={"Hopper-v5": None},
                       overrides=["train.target_scale=4", "search.guard=none"])
    run = tmp_path / "Hopper-v5" / "polish_t4" / "seed_1"
    run.mkdir(parents=True)
    rows = [{"iteration": i, "train/target_shift": 0.1, "train/trained_shift": 0.5 * i}
            for i in (1, 2)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    t4 = method_config(spec, "Hopper-v5", "polish_t4", 1)
    noise = method_config(spec, "Hopper-v5", "polish_t4_noise", 1)
    flip = method_config(spec, "Hopper-v5", "polish_t4_flip", 1)
    assert noise.algo.segment_length == flip.algo.segment_length == 4
    assert noise.train.target_noise == pytest.approx(0.75) and t4.train.target_noise == 0
    assert (noise.search.num_actions, noise.search.simulations) == (1, 0)
    assert flip.train.target_scale == -4.0 and t4.train.target_scale == 4.0
    assert flip.replace(**{"train.target_scale": 4.0, "run.logdir": t4.run.logdir}) == t4
    with pytest.raises(PolishError, match="polish_t8"):  # no polish_t8 run of seed 1 to size it
        method_config(spec, "Hopper-v5", "polish_t8_noise", 1)
    for t in SEGMENT_SWEEP:
        assert subject([f"polish_t{t}_flip", f"polish_t{t}_noise", f"polish_t{t}"],
                       LABELS) == f"polish_t{t}"
    assert main(["figure", "2", "--env", "Hopper-v5", "--methods", "polish_t16_flip", "--out",
                 str(tmp_path / "empty"), "--reuse-only"]) != 0
    assert "no finished run" in capsys.readouterr().err  # (a name accepted, not refused)


@pytest.mark.slow
def test_figure2_runs_all_methods_and_plots(ray_local, pretrained, tmp_path, capsys):
    out = tmp_path / "fig2"
    assert main(["figure", "2", "--env", "Hopper-v5", "--init", str(pretrained), "--config",
                 str(_tiny_base(tmp_path)), "--seeds", "0", "--ppo-envs", "1",
                 "--out", str(out)]) == 0
    assert (out / "figure2.png").stat().st_size > 10_000
    rows = _read(out / "figure2.csv")
    assert set(rows[0]) == {"env", "method", "axis", "x", "mean", "std", "seeds"}
    assert {r["method"] for r in rows} == {"polish", "bc", "dagger", "noise", "ppo",
                                           "ppo_steps"}
    assert {r["axis"] for r in rows} == {"iteration", "wall_clock_s", "real_env_steps",
                                         "env_steps"}
    iters = [r for r in rows if r["method"] == "polish" and r["axis"] == "iteration"]
    assert [float(r["x"]) for r in iters] == [0, 1, 2]
    table = (out / "figure2.md").read_text()
    for label in ("POLISH t=32", "BC (t=T)", "DAgger", "noise control", "PPO (same wall-clock)",
                  "PPO (same real env steps)", "Modelled on 32 workers"):
        assert label in table
    # PPO at POLISH's real env steps: its rollouts and its validation episodes, which the
    # search's simulated steps are not part of
    runs = _read(out / "figure2_runs.csv")
    polish = [r for r in runs if r["method"] == "polish"]
    polish_real = max(int(r["real_env_steps"]) for r in polish)
    assert polish_real < max(int(r["env_steps"]) for r in polish)
    polish_metrics = [json.loads(line) for line in
                      (out / "Hopper-v5" / "polish" / "seed_0" / "metrics.jsonl").open()]
    assert polish_real == sum(r.get("env_steps/rollout", 0) + r.get("env_steps/validation", 0)
                              for r in polish_metrics)
    assert sum(r.get("env_steps/validation", 0) for r in polish_metrics) > 0
    ppo_steps = max(int(r["real_env_steps"]) for r in runs if r["method"] == "ppo_steps")
    assert 0 < ppo_steps <= polish_real + 1  # (SB3 checks the budget after each env step)
    # the noise control: no search, targets of POLISH's measured shift
    noise = load_config(out / "Hopper-v5" / "noise" / "seed_0" / "config.yaml")
    assert noise.search.num_actions == 1 and noise.search.guard == "none"
    shifts = [r["train/trained_shift"] for r in polish_metrics if "train/trained_shift" in r]
    assert noise.train.target_noise == pytest.approx(sum(shifts) / len(shifts))
    # every final and the start on the same fresh episodes, each written beside its run
    reuse = ["figure", "2", "--env", "Hopper-v5", "--init", str(pretrained), "--config",
             str(_tiny_base(tmp_path)), "--seeds", "0", "--out", str(out), "--reuse-only"]
    assert main([*reuse, "--fresh-episodes", "3"]) == 0
    written = sorted(out.glob("Hopper-v5/*/seed_0/fresh_resets/final_6000000.json"))
    assert {p.parts[-4] for p in written} == {"polish", "bc", "dagger", "noise", "ppo",
                                              "ppo_steps"}
    start = json.loads((out / "Hopper-v5/fresh_resets/start_6000000.json").read_text())
    ppo = json.loads((out / "Hopper-v5/ppo/seed_0/fresh_resets/final_6000000.json").read_text())
    T = load_config(_tiny_base(tmp_path)).env.max_episode_steps  # (the figure's, for both)
    assert start["episodes"] == ppo["episodes"] == 3 and start["T"] == ppo["T"] == T
    assert len(ppo["lengths"]) == 3 and all(1 <= n <= T for n in ppo["lengths"])
    from polish_dist.api import evaluate  # (the same episodes as the eval command's)

    for policy, row in ((out / "Hopper-v5/ppo/seed_0/ppo.zip", ppo), (pretrained, start)):
        again = evaluate(policy, episodes=3, seed=6_000_000, max_episode_steps=T)[2]
        assert [float(r) for r in again] == row["returns"]
    table = (out / "figure2_fresh.md").read_text()
    assert "| Hopper-v5 | the start | |" in table and "DAgger" in table
    # finished runs are read, not run again, also without their checkpoints (docs/results
    # keeps only the metrics, configs and fresh returns)
    for checkpoints in out.glob("*/*/seed_*/checkpoints"):
        shutil.rmtree(checkpoints)
    stamps = {p: p.stat().st_mtime_ns for p in written}
    assert main(reuse) == 0
    assert main([*reuse, "--fresh-episodes", "3"]) == 0  # (read back: nothing evaluated)
    assert {p: p.stat().st_mtime_ns for p in written} == stamps
    assert (out / "figure2_fresh.md").read_text() == table
    capsys.readouterr()
    for flags, named in ((["--fresh-episodes", "4"], "holds 3 episodes from seed 6000000"),
                         (["--fresh-seed", "5"], "--fresh-seed 5 without --fresh-episodes"),
                         (["--fresh-episodes", "-1"], "--fresh-episodes -1: must be >= 1")):
        assert main([*reuse, *flags]) != 0
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and named in err[0], err
    assert {p: p.stat().st_mtime_ns for p in written} == stamps
    # the same command again reads them all; one asking for other runs is refused in one line
    # (a finished run is not mixed into another figure, and not removed)
    command = ["figure", "2", "--env", "Hopper-v5", "--init", str(pretrained), "--config",
               str(_tiny_base(tmp_path)), "--seeds", "0", "--ppo-envs", "1", "--out", str(out)]
    before = {p: p.read_bytes() for p in out.glob("*/*/seed_*/metrics.jsonl")}
    capsys.readouterr()
    assert main(command) == 0
    assert "[figure 2]" not in capsys.readouterr().out  # (nothing run: every run was read)
    for changed, key in ((["--set", "validation.z=2"], "validation.z"),
                         (["--ppo-envs", "2"], "n_envs")):
        assert main(command + changed) != 0
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "is a finished run with " + key in err[0], err
    assert {p: p.read_bytes() for p in out.glob("*/*/seed_*/metrics.jsonl")} == before


@pytest.mark.slow
def test_figure3_measures_improvement_and_kl_per_t(ray_local, pretrained, tmp_path):
    out = tmp_path / "fig3"
    assert main(["figure", "3", "--env", "Hopper-v5", "--init", str(pretrained), "--config",
                 str(_tiny_base(tmp_path)), "--t", "1", "4", "30", "--trajectories", "1",
                 "--seeds", "0", "--out", str(out)]) == 0
    assert (out / "figure3.png").stat().st_size > 10_000
    rows = _read(out / "figure3.csv")
    assert [int(r["t"]) for r in rows] == [1, 4, 30]
    assert {"improvement_mean", "improvement_std", "kl_mean", "kl_std", "segments",
            "mean_action_improvement_mean", "mean_action_improvement_pct"} <= set(rows[0])
    segs = _read(out / "figure3_segments.csv")
    by_t = {t: [s for s in segs if int(s["t"]) == t] for t in (1, 4, 30)}
    # t = 1 starts a segment at every state of the trajectory, t = 30 at one
    assert len(by_t[1]) >= len(by_t[4]) >= len(by_t[30]) == 1
