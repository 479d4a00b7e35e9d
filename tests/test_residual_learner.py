"""The residual learner (train.learner = residual): the initial policy frozen and a correction
beside it, refitted each iteration on every kept iteration's rows."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.algorithm.learning.make import make_learner
from polish_dist.algorithm.learning.residual_learner import BASE_FILE, ROWS_FILE, adds_nothing
from polish_dist.algorithm.policy import Policy
from polish_dist.algorithm.rollout import rollout
from polish_dist.algorithm.search.settings import SearchConfig
from polish_dist.algorithm.segments import run_segment
from polish_dist.cli import main
from polish_dist.config import from_dict
from polish_dist.errors import ConfigError


def _config(init, **train):
    return from_dict({"env": {"id": "Hopper-v5", "max_episode_steps": 60},
                      "policy": {"init": str(init)},
                      "algo": {"segment_length": 8, "rollouts": 2},
                      "train": {"learner": "residual", "residual_members": 2,
                                "residual_epochs": 40, **train},
                      "eval": {"episodes": 2}})


def _search(env, policy, seeds):
    """One iteration's search data: ``policy``'s rollouts from ``seeds``, a segment searched
    from every 8th state."""
    settings = SearchConfig(num_actions=16, simulations=0, rollout_steps=8)
    starts = [s for seed in seeds for s in rollout(env, policy, 8, seed).starts]
    return [run_segment(s, policy, 8, settings, seed=i, env=env) for i, s in enumerate(starts)]


@pytest.fixture(scope="module")
def searched(weak_hopper_policy):
    """Two iterations' search data from a briefly trained policy (the second from other
    starts)."""
    env = SnapshotEnv("Hopper-v5", max_episode_steps=60)
    fast = Policy.load_sb3(weak_hopper_policy).numpy()
    return env, _search(env, fast, (1, 2)), _search(env, fast, (3, 4))


def _means(policy, obs):
    return policy.numpy().mean(obs)


def test_starts_as_the_policy_fits_the_search_and_keeps_the_policy_units(searched,
                                                                         weak_hopper_policy):
    env, first, _ = searched
    learner = make_learner(_config(weak_hopper_policy), env)
    base = Policy.load_sb3(weak_hopper_policy)
    obs = np.concatenate([g.obs for g in first])
    # before any training: one fixed shape, the initial policy's function
    np.testing.assert_allclose(_means(learner.policy, obs), _means(base, obs), atol=1e-5)
    shapes = {k: v.shape for k, v in learner.policy.get_weights().items()}
    stats = learner.train(first, 1)
    assert {k: v.shape for k, v in learner.policy.get_weights().items()} == shapes
    assert stats.updates >= 1 and stats.mean_shift_std > 0.01  # it moved ...
    # ... toward the targets: nearer them than the policy was, in the policy's stds
    targets = learner.parts[0][1].target_mean  # the rows as trained on (train.target's)
    std = base.numpy().std
    before = np.sqrt(np.mean(((_means(base, obs) - targets) / std) ** 2))
    after = np.sqrt(np.mean(((_means(learner.policy, obs) - targets) / std) ** 2))
    assert after < before - 0.02
    # the value network and the policy's own units are the initial policy's
    w, b = learner.policy.get_weights(), base.get_weights()
    for key in b:
        if "value" in key:
            np.testing.assert_array_equal(w[key], b[key])
    first_layer = w["mlp_extractor.policy_net.0.weight"]
    np.testing.assert_array_equal(first_layer[:64], b["mlp_extractor.policy_net.0.weight"])


def test_a_target_equal_to_the_policy_changes_nothing(searched, weak_hopper_policy):
    env, first, _ = searched
    learner = make_learner(_config(weak_hopper_policy, target_scale=0.0), env)
    obs = np.concatenate([g.obs for g in first])
    before = _means(learner.policy, obs)
    stats = learner.train(first, 1)
    assert stats.trained_shift == 0.0
    np.testing.assert_allclose(_means(learner.policy, obs), before, atol=1e-5)
    # the fit kept its epoch 0, the initial policy's function, which the call says
    assert stats.updates == 0 and stats.unchanged == 1.0
    assert adds_nothing(learner.policy, learner.base)
    # and after a kept correction, a fit's epoch 0 (the initial policy again) is a change
    moved = make_learner(_config(weak_hopper_policy), env)
    assert moved.train(first, 1).unchanged == 0.0
    assert not adds_nothing(moved.policy, moved.base)
    again = make_learner(_config(weak_hopper_policy, target_scale=0.0), env)
    again.policy.set_weights(moved.policy.get_weights())  # (a kept correction in use)
    stats = again.train(first, 2)
    assert stats.updates == 0 and stats.unchanged == 0.0  # back to the initial policy: a move


@pytest.mark.parametrize("scale", [0.0, 4.0])
def test_an_unchanged_policy_is_not_validated_and_a_changed_one_is(scale, weak_hopper_policy):
    """The reference loop with validation on: a fit that hands back the policy in use (a
    target equal to it) runs no validation episodes and has no verdict; one that moves it is
    checked on its episodes, paid in real env steps."""
    from polish_dist.reference import run_reference

    config = from_dict({**_config(weak_hopper_policy, target_scale=scale).to_dict(),
                        "validation": {"episodes": 2}, "eval": {"episodes": 0}})
    history = run_reference(config, iterations=2).history
    for row in history[1:]:
        if scale == 0.0:
            assert row["train/unchanged"] == 1.0 and row["train/accepted"] is None
            assert row["env_steps/validation"] == 0 and row["validation/episodes"] == 0
        else:
            assert row["train/unchanged"] == 0.0 and row["train/accepted"] in (0.0, 1.0)
            assert row["env_steps/validation"] > 0 and row["validation/episodes"] == 2
    real = [r["env_steps/real_total"] for r in history]
    assert real[-1] - real[0] == sum(r["env_steps/rollout"] + r["env_steps/validation"]
                                     for r in history[1:])


def test_rows_aggregate_revert_drops_them_and_the_checkpoint_round_trips(searched,
                                                                         weak_hopper_policy):
    env, first, second = searched
    config = _config(weak_hopper_policy, weigh_by="spread", target_scale=2.0)
    learner = make_learner(config, env)
    one = learner.train(first, 1)
    kept = learner.policy.get_weights()
    two = learner.train(second, 2)
    assert two.dataset_size == one.dataset_size + two.new_rows  # both iterations' rows
    learner.revert()  # the second undone: its correction; its rows stay (the policy's states)
    assert learner.version == 1 and len(learner.parts) == 2
    now = learner.policy.get_weights()
    assert all(np.array_equal(now[k], kept[k]) for k in kept)
    files = learner.state_files()
    assert {BASE_FILE, ROWS_FILE, "policy.zip"} <= set(files)
    again = make_learner(config, env, files)
    w = again.policy.get_weights()
    assert all(np.array_equal(w[k], kept[k]) for k in kept)
    assert again.version == 1 and len(again.parts) == 2
    for i in range(2):
        np.testing.assert_array_equal(again.parts[i][1].target_mean,
                                      learner.parts[i][1].target_mean)
        np.testing.assert_array_equal(again.parts[i][2], learner.parts[i][2])
    # the same next step from the restored state as from the one it was saved from
    a, b = learner.train(first, 3), again.train(first, 3)
    assert a.dataset_size == one.dataset_size * 2 + two.new_rows
    assert a.loss == b.loss
    wa, wb = learner.policy.get_weights(), again.policy.get_weights()
    assert all(np.array_equal(wa[k], wb[k]) for k in wa)


def test_a_longer_step_is_taken_once_not_again_on_every_kept_iteration(searched,
                                                                       weak_hopper_policy):
    """target_scale 3 scales each row's offset before the fit: iteration 1's correction is
    about 3x the plain one's. Then an iteration searched by the kept policy, whose targets
    equal that policy (target_scale 0), leaves it where it is: the kept correction is in the
    new rows' targets, and nothing multiplies it again."""
    env, first, _ = searched
    obs = np.concatenate([g.obs for g in first])
    plain = make_learner(_config(weak_hopper_policy), env)
    plain.train(first, 1)
    config = _config(weak_hopper_policy, target_scale=3.0)
    learner = make_learner(config, env)
    base = _means(learner.policy, obs)
    learner.train(first, 1)
    kept = _means(learner.policy, obs)
    std = learner.policy.numpy().std

    def rms(a, b):
        return float(np.sqrt(np.mean(((a - b) / std) ** 2)))

    step, plain_step = rms(kept, base), rms(_means(plain.policy, obs), base)
    assert 2.0 * plain_step < step < 4.0 * plain_step
    # the kept policy searches, and its own means are the targets
    searched_by_kept = _search(env, learner.policy.numpy(), (5, 6))
    still = make_learner(_config(weak_hopper_policy, target_scale=0.0), env,
                         learner.state_files())
    still.train(searched_by_kept, 2)
    assert still.parts[-1][0] == 2 and len(still.parts) == 2
    assert rms(_means(still.policy, obs), kept) < 0.2 * step  # a multiplier: 2x step


@pytest.mark.parametrize("key,value,named", [
    ("ppo_coef", 0.5, "train.ppo_coef"), ("kl_coef", 1.0, "train.kl_coef"),
    ("residual_members", 0, "train.residual_members"), ("residual_epochs", 0, "train.residual_epochs"),
])
def test_settings_that_do_not_apply_are_refused(key, value, named, tmp_path):
    with pytest.raises(ConfigError, match=named):
        _config(tmp_path / "p.zip", **{key: value})


def test_weighing_the_policy_learner_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="train.weigh_by"):
        _config(tmp_path / "p.zip", learner="policy", weigh_by="spread")


def test_a_warm_fit_starts_at_the_policy_in_use(searched, weak_hopper_policy):
    """``bench refit --warm-start``: epoch 0 of a fit from the kept correction (its members
    read back from the published actor, ``distillation.residual_members``) is the policy in
    use; from zero it is the initial policy. A checkpoint's round trip keeps the members."""
    from polish_dist.algorithm.learning.residual_learner import fit_correction

    env, first, second = searched
    learner = make_learner(_config(weak_hopper_policy), env)
    learner.train(first, 1)
    obs = np.concatenate([g.obs for g in second])
    moved = np.abs(_means(learner.policy, obs) - _means(learner.base, obs)).max()
    assert moved > 1e-3  # (a correction to start from)
    rows = learner.rows()
    for start, expected in ((learner.kept_members(), learner.policy), (None, learner.base)):
        fit = fit_correction(learner.base, *rows, epochs=0, members=2, weigh_by="none",
                             seed=5, start=start)
        np.testing.assert_allclose(_means(fit.student, obs), _means(expected, obs), atol=1e-5)
    again = make_learner(_config(weak_hopper_policy), env, learner.state_files())
    for a, b in zip(again.kept_members(), learner.kept_members()):
        for pa, pb in zip(a.parameters(), b.parameters()):
            np.testing.assert_array_equal(pa.detach().numpy(), pb.detach().numpy())


@pytest.mark.slow
def test_a_run_resumed_mid_way_ends_where_an_uninterrupted_one_does(tmp_path, ray_local):
    """Through the driver and the learner actor: 3 iterations straight against 2 and a resume,
    the final policies equal to the last bit; the policy a run gives back opens with eval."""
    common = ["--config", "configs/smoke.yaml", "--set", "train.learner=residual",
              "--set", "train.residual_members=2", "--set", "train.residual_epochs=20",
              "--set", "run.workers=2"]
    assert main(["run", *common, "--iterations", "3", "--logdir", str(tmp_path / "a")]) == 0
    assert main(["run", *common, "--iterations", "2", "--logdir", str(tmp_path / "b")]) == 0
    assert main(["run", *common, "--iterations", "3", "--logdir", str(tmp_path / "b"),
                 "--resume"]) == 0
    a = Policy.load_sb3(tmp_path / "a" / "checkpoints" / "iter_00003" / "policy.zip")
    b = Policy.load_sb3(tmp_path / "b" / "checkpoints" / "iter_00003" / "policy.zip")
    wa, wb = a.get_weights(), b.get_weights()
    assert all(np.array_equal(wa[k], wb[k]) for k in wa)
    rows = [json.loads(line) for line in (tmp_path / "a" / "metrics.jsonl").open()][1:]
    # each iteration trains on its own rows and every earlier iteration's (kept or not)
    for i, row in enumerate(rows):
        before = sum(r["train/new_rows"] for r in rows[:i])
        assert row["train/dataset_size"] == row["train/new_rows"] + before
    out = tmp_path / "eval.json"
    assert main(["eval", str(tmp_path / "a" / "checkpoints" / "iter_00003" / "policy.zip"),
                 "--episodes", "2", "--returns", str(out)]) == 0
    assert len(json.loads(out.read_text())["returns"]) == 2


def test_rows_without_a_spread_count_alike(searched, weak_hopper_policy):
    """The noise control searches one candidate (no spread anywhere): weighing by spread
    then weighs every row alike rather than none."""
    import dataclasses

    env, first, _ = searched
    flat = [dataclasses.replace(g, q=np.zeros_like(g.q)) for g in first]
    config = _config(weak_hopper_policy, weigh_by="spread", target_noise=0.5)
    plain = make_learner(_config(weak_hopper_policy, target_noise=0.5), env)
    weighted = make_learner(config, env)
    a, b = plain.train(flat, 1), weighted.train(flat, 1)
    assert a.loss == b.loss and b.updates == a.updates


def test_bench_refit_redraws_the_fit_and_a_seed_redrawn_is_the_same_fit(searched,
                                                                         weak_hopper_policy,
                                                                         tmp_path, capsys):
    """``bench refit`` on a checkpoint of two iterations: a fit is a function of its seed (the
    control: the same seed twice lands on the same correction), another seed lands elsewhere,
    and the report counts the checkpoint's rows and every epoch of each fit."""
    from polish_dist.run_dir import save_checkpoint

    env, first, second = searched
    config = _config(weak_hopper_policy)
    learner = make_learner(config, env)
    learner.train(first, 1)
    learner.train(second, 2)
    run = tmp_path / "run"
    save_checkpoint(run, 2, learner.state_files(), {"iteration": 2, "config": config.to_dict()},
                    keep=None, best=None)
    out = tmp_path / "refit"
    assert main(["bench", "refit", str(run), "--seeds", "3", "3", "4", "--epochs", "6",
                 "--out", str(out)]) == 0
    assert "fits apart" in capsys.readouterr().out
    report = json.loads((out / "refit.json").read_text())
    assert report["rows"] == sum(len(g.obs) for g in first + second)
    assert report["newest_rows"] == sum(len(g.obs) for g in second)
    assert report["iterations"] == [1, 2]
    assert [len(f["held_out_curve"]) for f in report["fits"]] == [7, 7, 7]  # epochs 0..6
    for apart in report["apart"]:
        same, other, _ = apart["pairs"]  # (3, 3), (3, 4), (3, 4)
        assert same["seeds"] == [3, 3] and same["distance"] == 0.0
        assert other["distance"] > 1e-4
    moved = report["move"][0]["from_policy_in_use"]
    assert moved[0] == moved[1] and moved[2] > 0
    # --members: the fit averages that many members (the run's 2 the default); seed 3 with
    # 3 members is another fit than seed 3 with 2
    assert report["members"] == report["run_members"] == 2
    assert main(["bench", "refit", str(run), "--seeds", "3", "4", "--epochs", "6",
                 "--members", "3", "--out", str(out)]) == 0
    wider = json.loads((out / "refit.json").read_text())
    assert wider["members"] == 3 and wider["run_members"] == 2
    assert wider["move"][0]["from_policy_in_use"][0] != moved[0]
    capsys.readouterr()
    # a warm start's members are the kept correction's: another count is refused
    assert main(["bench", "refit", str(run), "--warm-start", "--members", "3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "3 members with a warm start" in err[0], err


def test_bench_refit_refuses_what_it_can_not_refit(tmp_path, ray_local, capsys):
    from polish_dist import train

    from conftest import tiny_config

    run = tmp_path / "policy_run"
    train(tiny_config(run), display=False)
    for argv, named in ((["bench", "refit", str(run)], "train.learner = 'policy'"),
                        (["bench", "refit", str(run), "--seeds", "2", "2"], "--seeds 2 2"),
                        (["bench", "refit", str(run), "--members", "0"], "--members 0"),
                        (["bench", "refit", str(tmp_path / "none")], "no checkpoint")):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and named in err[0], err
    # The Python API refuses what the command refuses: a 0 must not fall back to the run's count.
    from polish_dist.errors import PolishError
    from polish_dist.studies.refit import refit_study

    for kwargs, named in (({"members": 0}, "--members 0"), ({"epochs": 0}, "--epochs 0")):
        with pytest.raises(PolishError, match=named):
            refit_study(run, [1, 2], **kwargs)


# ---------------------------------------------------------------------- algo.rollout_policy
def test_rolling_out_the_candidate_needs_the_residual_learner(tmp_path):
    with pytest.raises(ConfigError, match="algo.rollout_policy.*train.learner = residual"):
        _config(tmp_path / "p.zip", learner="policy").replace(
            **{"algo.rollout_policy": "candidate"})
    with pytest.raises(ConfigError, match="algo.rollout_policy = 'best'"):
        _config(tmp_path / "p.zip").replace(**{"algo.rollout_policy": "best"})


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_an_undone_candidate_stays_published_and_in_the_checkpoint(searched,
                                                                   weak_hopper_policy):
    """Before any fit the candidate is the policy in use; after a fit that validation undid,
    the policy in use goes back and the candidate stays the fit, under its own version, and a
    checkpoint's round trip keeps it."""
    from polish_dist.algorithm.learning.residual_learner import CANDIDATE_FILE

    env, first, _ = searched
    config = _config(weak_hopper_policy).replace(**{"algo.rollout_policy": "candidate"})
    learner = make_learner(config, env)
    start = learner.get_weights()
    assert learner.candidate_weights().version == 0
    assert _same(learner.candidate_weights().state_dict, start.state_dict)
    learner.train(first, 1)
    fitted = learner.get_weights().state_dict
    learner.revert()
    assert _same(learner.get_weights().state_dict, start.state_dict)
    candidate = learner.candidate_weights()
    assert candidate.version == 1 and learner.get_weights().version == 0
    assert _same(candidate.state_dict, fitted) and not _same(fitted, start.state_dict)
    files = learner.state_files()
    assert CANDIDATE_FILE in files
    again = make_learner(config, env, files)
    assert _same(again.candidate_weights().state_dict, fitted)
    assert again.candidate_weights().version == 1
    assert _same(again.get_weights().state_dict, start.state_dict)


def _always_undone(init, rollout_policy: str):
    """A reference run whose every update validation undoes (a z no paired draw reaches)."""
    return from_dict({**_config(init).to_dict(), "validation": {"episodes": 2, "z": 1e9},
                      "eval": {"episodes": 2}}).replace(**{"algo.rollout_policy": rollout_policy})


def test_rollouts_are_the_candidates_while_the_run_hands_back_the_incumbent(
        weak_hopper_policy):
    """Every update undone: with ``incumbent`` iteration 2 rolls out the initial policy again;
    with ``candidate`` it rolls out iteration 1's fit, and its rows are that rollout's states
    labelled by the search around the initial policy (the policy in use); both hand back and
    evaluate the same initial policy."""
    from polish_dist.algorithm.envs import make_env
    from polish_dist.algorithm.schedule import rollout_seed, segment_seed
    from polish_dist.reference import iteration_segments, run_reference

    runs = {m: run_reference(_always_undone(weak_hopper_policy, m), iterations=2)
            for m in ("incumbent", "candidate")}
    for run in runs.values():
        assert [r["train/accepted"] for r in run.history[1:]] == [0.0, 0.0]
    inc, cand = runs["incumbent"], runs["candidate"]
    # the metrics name what rolled out: the start policy twice, or the start then fit 1
    assert [r["rollout/policy_version"] for r in inc.history[1:]] == [0, 0]
    assert [r["rollout/policy_version"] for r in cand.history[1:]] == [0, 1]
    assert [r["eval/return_mean"] for r in inc.history] == \
        [r["eval/return_mean"] for r in cand.history]
    assert _same(inc.learner.get_weights().state_dict, cand.learner.get_weights().state_dict)
    np.testing.assert_array_equal(inc.learner.parts[0][1].obs, cand.learner.parts[0][1].obs)
    assert inc.learner.parts[1][1].obs.shape != cand.learner.parts[1][1].obs.shape or \
        not np.array_equal(inc.learner.parts[1][1].obs, cand.learner.parts[1][1].obs)
    # iteration 2's first rows: the candidate's first start state, the search around the
    # policy in use from it
    config = cand.config
    env = make_env(config.env)
    fit_1 = make_learner(config, env)
    start_policy = fit_1.get_weights().numpy_policy()
    fit_1.train(iteration_segments(config, env, start_policy, 1)[1], 1)
    t = config.algo.segment_length
    start = rollout(env, fit_1.get_weights().numpy_policy(), t,
                    rollout_seed(config.run.seed, 2, 0)).starts[0]
    segment = run_segment(start, start_policy, t, config.search,
                          segment_seed(config.run.seed, 2, 0, 0), env=env)
    rows = cand.learner.parts[1][1]
    np.testing.assert_array_equal(rows.obs[:len(segment.obs)], segment.obs)
    np.testing.assert_allclose(rows.search_mean[:len(segment.obs)],
                               start_policy.mean(segment.obs), atol=1e-6)


@pytest.mark.slow
def test_the_candidate_survives_a_resume_and_a_killed_learner(tmp_path, ray_local):
    """Through the driver: rolling out the candidate with every update undone, 3 iterations
    straight, 2 and a resume, and 3 with the learner killed before iteration 3's first call
    (the candidate's publish) all store the same rows, which are the reference loop's: a
    restored learner rolls out the candidate from its checkpoint, not the incumbent."""
    from conftest import tiny_config

    from polish_dist import train
    from polish_dist.checkpoint import latest_checkpoint, read_checkpoint
    from polish_dist.reference import run_reference
    from polish_dist.testing import KillLearner

    over = {"train.learner": "residual", "train.residual_members": 2,
            "train.residual_epochs": 20, "validation.z": 1e9, "algo.rollout_policy": "candidate"}

    def rows(logdir):
        files = read_checkpoint(latest_checkpoint(logdir / "checkpoints"))
        return np.load(io.BytesIO(files[ROWS_FILE]))

    results = {"a": train(tiny_config(tmp_path / "a", **over, **{"algo.iterations": 3}),
                          display=False)}
    assert [r["train/accepted"] for r in results["a"].history[1:]] == [0.0] * 3
    train(tiny_config(tmp_path / "b", **over, **{"algo.iterations": 2}), display=False)
    results["b"] = train(tiny_config(tmp_path / "b", **over, **{"algo.iterations": 3}),
                         resume=True, display=False)
    killer = KillLearner(iteration=3, during="between")
    results["c"] = train(tiny_config(tmp_path / "c", **over, **{"algo.iterations": 3}),
                         display=False, callbacks=[killer])
    assert killer.fired
    reference = run_reference(tiny_config(tmp_path / "r", **over, **{"algo.iterations": 3}))
    expected = np.concatenate([p[1].obs for p in reference.learner.parts])
    assert [r["rollout/policy_version"] for r in reference.history[1:]] == [0, 1, 2]
    for name in "abc":
        z = rows(tmp_path / name)
        got = np.concatenate([z[f"{i}/obs"] for i in range(3)])
        np.testing.assert_array_equal(got, expected, err_msg=name)
        assert [r["rollout/policy_version"] for r in results[name].history[1:]] == \
            [0, 1, 2], name


def test_eval_candidate_evaluates_the_undone_fit_and_refuses_where_there_is_none(
        searched, weak_hopper_policy, tmp_path, capsys):
    """``polish-dist eval --candidate`` runs a checkpoint's last fit, kept or undone: the same
    episodes as that fit's weights run directly, other returns than the policy in use's (the
    start, after the undo); a policy file or a checkpoint without a fit is refused in one line."""
    from polish_dist.algorithm.rollout import episodes
    from polish_dist.checkpoint import write_checkpoint

    env, first, _ = searched
    config = _config(weak_hopper_policy).replace(**{"algo.rollout_policy": "candidate"})
    learner = make_learner(config, env)
    unfitted = write_checkpoint(tmp_path / "unfitted", 0, learner.state_files())
    learner.train(first, 1)
    fitted = learner.get_weights().state_dict
    learner.revert()
    ckpt = write_checkpoint(tmp_path / "ckpts", 1, learner.state_files())
    policy = learner.policy  # (the residual actor, after the undo the start's function)
    start = [r for r, _ in episodes(env, policy.numpy(), 3, 7, True)]
    policy.set_weights(fitted)
    want = [r for r, _ in episodes(env, policy.numpy(), 3, 7, True)]
    assert not np.allclose(want, start)
    got = {}
    for flag in ("--candidate", None):
        out = tmp_path / f"{flag}.json"
        argv = ["eval", str(ckpt), "--episodes", "3", "--seed", "7", "--max-episode-steps",
                "60", "--returns", str(out)] + ([flag] if flag else [])
        assert main(argv) == 0
        got[flag] = json.loads(out.read_text())
    assert "its last fit (candidate.pt)" in capsys.readouterr().out
    np.testing.assert_allclose(got["--candidate"]["returns"], want, rtol=1e-6)
    assert got["--candidate"]["candidate"] is True
    np.testing.assert_allclose(got[None]["returns"], start, rtol=1e-6)
    for bad, message in ((weak_hopper_policy, "is a policy file, which holds no candidate"),
                         (unfitted, "holds no candidate.pt")):
        assert main(["eval", str(bad), "--candidate", "--episodes", "1"]) != 0
        assert message in capsys.readouterr().err
