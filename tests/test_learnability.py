"""How learnable an expert is: its systematic share, the denoised expert, the distillation
ceiling; each on a case whose answer is known, and the shipped search measured by the CLI."""

import json

import numpy as np
import pytest

from polish_dist.algorithm.distillation import (Labelled, _residual_net, fit_residual,
                                                fit_student, loss_weights, student_episode,
                                                scale_residuals, widen, with_residuals)
from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
from polish_dist.algorithm.expert import mean_action_episode
from polish_dist.algorithm.learnability import (ExpertChoice, action_spread, denoised_episode,
                                                deviations, in_neighbourhood, rescue,
                                                search_choice, seed_averaged, systematic_share)
from polish_dist.algorithm.policy import Policy
from polish_dist.errors import EnvError, PolicyError
from polish_dist.algorithm.rollout import rollout
from polish_dist.algorithm.search.settings import SearchConfig
from polish_dist.algorithm.learning.targets import TargetSpec
from polish_dist.cli import main

POLICY = "policies/Hopper-v5/ppo.zip"


@pytest.fixture(scope="module")
def hopper():
    env = SnapshotEnv("Hopper-v5", max_episode_steps=80)
    policy = Policy.load_sb3(POLICY)
    states = rollout(env, policy.numpy(), 1, 7).starts
    return env, policy, states


def _fixed_offset(policy):
    """A deterministic expert: the mean moved by half a std, its sign set by the state."""
    fast = policy.numpy()

    def choose(env, state, seed):
        obs = env.restore(state)
        a = fast.mean(obs) + 0.5 * fast.std * np.sign(obs[:env.act_dim])
        return ExpertChoice(a, a, 0)

    return choose


def _pure_noise(policy):
    """An expert whose deviation is fresh noise at every call: nothing in it is learnable."""
    fast = policy.numpy()

    def choose(env, state, seed):
        obs = env.restore(state)
        a = fast.mean(obs) + 0.5 * fast.std * np.random.default_rng(seed).standard_normal(
            env.act_dim)
        return ExpertChoice(a, a, 0)

    return choose


def test_a_deterministic_expert_is_all_systematic_and_pure_noise_none(hopper):
    env, policy, states = hopper
    seeds = [[10 * i + j for j in range(4)] for i in range(len(states))]
    d = deviations(env, policy.numpy(), _fixed_offset(policy), states, seeds)
    assert d["taken"].shape == (len(states), 4, env.act_dim)
    assert systematic_share(d["taken"]) == pytest.approx(1.0, abs=1e-9)
    noise = deviations(env, policy.numpy(), _pure_noise(policy), states, seeds)
    assert abs(systematic_share(noise["target"])) < 0.1
    # half systematic: the fixed offset plus noise of the same size
    both = d["target"] + noise["target"]
    assert 0.3 < systematic_share(both) < 0.7


def test_the_share_needs_two_seeds():
    with pytest.raises(ValueError, match="seeds >= 2"):
        systematic_share(np.zeros((5, 1, 3)))


def test_the_shipped_search_is_a_function_of_its_seed_and_the_state(hopper):
    env, policy, states = hopper
    expert = search_choice(policy.numpy(), SearchConfig(num_actions=4, simulations=0,
                                                        rollout_steps=8), TargetSpec())
    a, b = expert(env, states[20], 3), expert(env, states[20], 3)
    assert np.array_equal(a.taken, b.taken) and np.array_equal(a.target, b.target)
    assert a.env_steps >= 4 * 8
    c = expert(env, states[20], 4)
    assert not np.array_equal(a.taken, c.taken)  # another seed, other candidates


def test_the_denoised_expert_of_a_target_equal_to_the_policy_is_the_mean_action(hopper):
    env, policy, _ = hopper
    fast = policy.numpy()

    def none(env, state, seed):
        m = fast.mean(env.restore(state))
        return ExpertChoice(m, m, 0)

    base = mean_action_episode(env, fast, 11)
    e = denoised_episode(env, fast, none, 11, lambda n: [n, n + 1])
    assert e.length == base.length and e.episode_return == pytest.approx(base.episode_return,
                                                                         abs=1e-9)
    moved = denoised_episode(env, fast, _fixed_offset(policy), 11, lambda n: [n, n + 1])
    assert moved.episode_return != pytest.approx(base.episode_return, abs=1e-6)


def test_the_seed_averaged_expert_keeps_what_is_systematic_and_shrinks_the_luck(hopper):
    env, policy, states = hopper
    fast = policy.numpy()
    fixed, noise = _fixed_offset(policy), _pure_noise(policy)
    s = states[10]
    a = fixed(env, s, 0)
    assert np.allclose(seed_averaged(fixed, 4)(env, s, 123).target, a.target)
    # pure noise of 0.5 std per call: the average of 16 calls has 1/4 of its size
    mean = fast.mean(env.restore(s))
    d = np.stack([(seed_averaged(noise, 16)(env, s, k).target - mean) / fast.std
                  for k in range(40)])
    assert 0.08 < np.sqrt(np.mean(d ** 2)) < 0.18
    # the denoised episode labels each state it visits with that average
    e = denoised_episode(env, fast, fixed, 11, lambda n: [n, n + 1])
    assert e.obs.shape == (e.length, env.obs_dim) and e.targets.shape == (e.length, env.act_dim)
    assert np.allclose(e.targets[5], fixed(env, _state_after(env, fast, fixed, 11, 5), 0).target)


def test_a_widened_student_starts_as_the_policy_and_learns(hopper):
    env, policy, states = hopper
    wide = widen(policy, 256)
    assert wide.torch.net_arch["pi"] == [256, 256]
    obs = np.stack([s.obs for s in states])
    assert np.allclose(np.stack([wide.numpy().mean(o) for o in obs]),
                       np.stack([policy.numpy().mean(o) for o in obs]), atol=1e-6)
    assert np.array_equal(wide.numpy().std, policy.numpy().std)
    with pytest.raises(PolicyError, match="width of 32"):
        widen(policy, 32)
    # fitted to a deterministic expert, it starts where the policy is and moves toward it
    expert = _fixed_offset(policy)
    train = Labelled.join([student_episode(env, policy.numpy(), s, expert, lambda n: n)
                           for s in (1, 2)])
    fit = fit_student(policy, train, train, epochs=30, learning_rate=1e-4, width=256)
    assert fit.start_held_out_error == pytest.approx(0.5, abs=0.02)
    assert fit.held_out_error < 0.5 * fit.start_held_out_error


def test_a_residual_student_is_the_policy_plus_its_members_average_in_one_sb3_actor(
        hopper, tmp_path):
    env, policy, states = hopper
    obs = np.stack([s.obs for s in states])
    fast = policy.numpy()
    torch = pytest.importorskip("torch")
    torch.manual_seed(3)
    members = [_residual_net(policy, 16) for _ in range(3)]
    for m in members:  # (heads not zero, so each member's part shows)
        torch.nn.init.normal_(m[-1].weight, std=0.5)
        torch.nn.init.normal_(m[-1].bias, std=0.5)
    student = with_residuals(policy, members)
    assert student.torch.net_arch["pi"] == [64 + 3 * 16] * 2
    x = torch.as_tensor(policy.obs_norm(obs) if policy.obs_norm else obs, dtype=torch.float32)
    with torch.no_grad():
        average = torch.stack([m(x) for m in members]).mean(0).numpy()
    assert np.allclose(student.numpy().mean_rows(obs), fast.mean_rows(obs) + fast.std * average,
                       atol=1e-5)
    # saved and opened again it is the same actor (what `polish-dist eval` and `run --init` read)
    again = Policy.load_sb3(student.save_sb3(tmp_path / "residual.zip"))
    assert np.allclose(again.numpy().mean_rows(obs), student.numpy().mean_rows(obs), atol=1e-6)
    # its correction scaled: doubled, kept, or refused at 0; the policy's own units untouched
    offset = student.numpy().mean_rows(obs) - fast.mean_rows(obs)
    doubled = scale_residuals(student, policy, 2.0)
    assert np.allclose(doubled.numpy().mean_rows(obs) - fast.mean_rows(obs), 2 * offset, atol=1e-5)
    assert np.allclose(scale_residuals(student, policy, 1.0).numpy().mean_rows(obs),
                       student.numpy().mean_rows(obs), atol=1e-6)
    assert np.allclose(student.numpy().mean_rows(obs) - fast.mean_rows(obs), offset)  # (a copy)
    with pytest.raises(ValueError, match="must be > 0, not 0"):
        scale_residuals(student, policy, 0.0)
    # a fresh member (zero head) changes nothing
    assert np.array_equal(with_residuals(policy, [_residual_net(policy, 8)]).numpy()
                          .mean_rows(obs), fast.mean_rows(obs))
    # fitted to a deterministic expert it moves toward it; to the policy itself, not at all
    expert = _fixed_offset(policy)
    train = Labelled.join([student_episode(env, fast, s, expert, lambda n: n) for s in (1, 2, 3)])
    held = student_episode(env, fast, 4, expert, lambda n: n)
    fit = fit_residual(policy, train, held, epochs=60, width=32, members=2)
    assert fit.start_held_out_error == pytest.approx(0.5, abs=0.02)
    assert fit.held_out_error < 0.4 * fit.start_held_out_error and fit.epoch > 0
    assert len(fit.curve) == 61 and min(h for _, h in fit.curve) == fit.held_out_error
    kept = fit.student.numpy().mean_rows(held.obs)
    assert np.sqrt(np.mean(((kept - held.targets) / fast.std) ** 2)) == pytest.approx(
        fit.held_out_error, abs=1e-4)  # (the assembled actor is the fit that was measured)
    same = Labelled(held.obs, fast.mean_rows(held.obs))
    control = fit_residual(policy, same, same, epochs=3, members=2)
    assert control.epoch == 0 and control.held_out_error < 1e-6
    assert np.allclose(control.student.numpy().mean_rows(obs), fast.mean_rows(obs), atol=1e-9)


class _Pushing:
    """An actor that pushes every joint to its upper bound: Hopper falls within 40 steps."""

    def __init__(self, env):
        self.high = env.action_space.high

    def mean(self, obs):
        return self.high.copy()


def test_the_rescue_replays_an_early_end_exactly_and_a_good_expert_can_avoid_it(hopper):
    env, policy, _ = hopper
    actor = _Pushing(env)
    itself = lambda e, state, seed: ExpertChoice(actor.mean(None), actor.mean(None), 0)  # noqa: E731
    r = rescue(env, actor, itself, 1, notice=5, hold=5, after=10)
    assert r is not None and 5 <= r.end < 40
    # the actor taking over from its own state ends where it ended (deterministic); pushing on
    # from a copy a hair away ends too
    assert not r.expert_kept_up and not r.control_kept_up
    # an expert that acts like the trained policy keeps the episode up from 5 steps before
    fast = policy.numpy()
    good = lambda e, state, seed: ExpertChoice(fast.mean(e.restore(state)),  # noqa: E731
                                               fast.mean(e.restore(state)), 0)
    saved = rescue(env, actor, good, 1, notice=5, hold=10, after=0)
    assert saved.end == r.end and saved.expert_kept_up
    # an episode that reaches T, or ends before the notice, is no early end to try
    assert rescue(env, fast, good, 1, notice=5) is None
    assert rescue(env, actor, itself, 1, notice=r.end + 1) is None


def _state_after(env, fast, expert, seed, n):
    """The state the denoised episode of a deterministic ``expert`` reaches after n steps."""
    env.reset(seed=seed)
    low, high = env.action_space.low, env.action_space.high
    for _ in range(n):
        st = env.snapshot()
        a = np.clip(expert(env, st, 0).target, low, high)
        env.restore(st)
        env.step(a)
    return env.snapshot()


def test_a_student_learns_a_deterministic_expert_and_ignores_one_equal_to_itself(hopper):
    env, policy, _ = hopper
    expert = _fixed_offset(policy)
    train = Labelled.join([student_episode(env, policy.numpy(), s, expert, lambda n: n)
                           for s in (1, 2, 3)])
    held = student_episode(env, policy.numpy(), 4, expert, lambda n: n)
    fit = fit_student(policy, train, held, epochs=30)
    # the offset is 0.5 std in every dim: the policy starts 0.5 from its target
    assert fit.start_held_out_error == pytest.approx(0.5, abs=0.02)
    assert fit.held_out_error < 0.5 * fit.start_held_out_error and fit.epoch > 0
    assert len(fit.curve) == 31 and fit.curve[0][1] == fit.start_held_out_error
    assert min(h for _, h in fit.curve) == fit.held_out_error
    same = Labelled(held.obs, policy.numpy().mean_rows(held.obs))
    control = fit_student(policy, same, same, epochs=5)
    assert control.epoch == 0 and control.held_out_error < 1e-4


def test_a_state_rebuilt_from_its_observation_steps_as_the_state_does(hopper):
    env, policy, states = hopper
    rng = np.random.default_rng(0)
    for state in states[1:3]:
        a = rng.uniform(-0.5, 0.5, env.act_dim)
        env.restore(state)
        want = env.step(a)
        env.reset(seed=99)  # (somewhere else entirely first)
        rebuilt = env.state_from_obs(state.obs)
        assert rebuilt.steps == 0 and np.array_equal(rebuilt.obs, state.obs)
        got = env.step(a)
        assert np.allclose(got.obs, want.obs, atol=1e-9) and got.reward == pytest.approx(
            want.reward, abs=1e-9)
    # Ant's observation drops x and y and ends with contact forces no restore recomputes
    ant = SnapshotEnv("Ant-v5")
    ant.reset(seed=1)
    for _ in range(30):
        ant.step(0.3 * rng.uniform(-1, 1, ant.act_dim))
    state, a = ant.snapshot(), 0.3 * rng.uniform(-1, 1, ant.act_dim)
    want = ant.step(a)
    ant.reset(seed=2)
    assert np.array_equal(ant.state_from_obs(state.obs).obs, state.obs)
    got = ant.step(a)
    assert np.allclose(got.obs, want.obs, atol=1e-9)
    assert got.reward == pytest.approx(want.reward, abs=1e-2)  # (positions a step fresher)
    with pytest.raises(EnvError, match="does not hold its state"):
        env.state_from_obs(states[1].obs[:4])


def test_the_action_spread_is_the_searchs_own_and_weights_are_capped(hopper):
    env, policy, states = hopper
    spread = action_spread(policy.numpy(), SearchConfig(num_actions=8, simulations=0,
                                                        rollout_steps=4))
    values = [spread(env, st, 3) for st in states[30:33]]
    assert all(v > 0 and steps > 0 for v, steps in values)
    assert spread(env, states[30], 3) == values[0]  # a function of the state and the seed
    w = loss_weights(np.array([0.0, 1.0, 2.0, 30.0]), 2.0, 5.0)
    assert w.tolist() == [0.0, 0.5, 1.0, 5.0]
    with pytest.raises(ValueError, match="scale"):
        loss_weights(np.ones(2), 0.0, 5.0)


def test_a_weighted_student_follows_the_states_that_count(hopper):
    env, policy, _ = hopper
    fast = policy.numpy()
    # the same states labelled twice: half a std up with weight 1, half a std down with
    # weight 0; unweighted the two cancel, weighted the student follows the first
    obs = np.array([st.obs for seed in (1, 2, 3, 4) for st in rollout(env, fast, 1, seed).starts])
    up = fast.mean_rows(obs) + 0.5 * fast.std
    down = fast.mean_rows(obs) - 0.5 * fast.std
    data = Labelled(obs, up)
    train = Labelled(np.concatenate([data.obs, data.obs]), np.concatenate([up, down]),
                     weights=np.concatenate([np.ones(len(data)), np.zeros(len(data))]))
    held = Labelled(data.obs, up, weights=np.ones(len(data)))
    for fit in (fit_student(policy, train, held, epochs=20),
                fit_residual(policy, train, held, epochs=20, members=2, width=16)):
        assert fit.start_held_out_error == pytest.approx(0.5, abs=0.02)
        assert fit.held_out_error < 0.25 and fit.plain_held_out_error == pytest.approx(
            fit.held_out_error, abs=1e-6)
    even = fit_student(policy, Labelled(train.obs, train.targets), held, epochs=20)
    assert even.held_out_error > 0.4  # unweighted: pulled both ways, it stays near the mean
    with pytest.raises(ValueError, match="weighted and unweighted"):
        Labelled.join([train, data])


def test_bench_expert_learnability_writes_its_measurements(tmp_path, capsys):
    out = tmp_path / "l"
    rc = main(["bench", "expert", "--config", "configs/hopper.yaml",
               "--set", "env.max_episode_steps=40", "--set", "search.num_actions=4",
               "--set", "search.rollout_steps=8", "--episodes", "0", "--starts", "0",
               "--rollouts", "1", "--learnability", "6", "--expert-seeds", "3",
               "--denoised-episodes", "1", "--distill-episodes", "2", "--dagger-rounds", "1",
               "--dagger-episodes", "1", "--student-episodes", "1", "--epochs", "3",
               "--out", str(out)])
    assert rc == 0
    s = json.loads((out / "learnability.json").read_text())
    assert s["shares"]["states"] == 6 and s["shares"]["seeds"] == 3
    assert -1.0 < s["shares"]["target"] <= 1.0 and 4 < s["shares"]["env_steps_per_call"] <= 4 * 9
    assert s["denoised"]["n"] == 1 and np.isfinite(s["denoised"]["b"])
    assert [r["round"] for r in s["distillation"]["rounds"]] == [0, 1]
    assert s["distillation"]["rounds"][1]["states"] > s["distillation"]["rounds"][0]["states"]
    # the share of the way to the expert is read on one set of resets, the evaluation ones
    g, last = s["distillation"], s["distillation"]["rounds"][1]
    if g["expert_return"] > g["start_return"]:
        assert g["share_of_gap"] == pytest.approx((last["student_return"] - g["start_return"])
                                                  / (g["expert_return"] - g["start_return"]))
    else:  # an expert no better than the start has no way to go
        assert np.isnan(g["share_of_gap"])
    assert g["against_halfway"] == pytest.approx(
        last["student_return"] - (g["start_return"] + g["expert_return"]) / 2)
    assert "systematic share" in (out / "learnability.md").read_text()
    first = s["distillation"]["rounds"][0]
    assert first["learning_rate"] in (1e-3, 1e-4, 1e-5) and len(first["by_learning_rate"]) == 3
    assert first["held_out_error"] == min(f["held_out_error"] for f in first["by_learning_rate"])
    assert len(first["curve"]) == 4  # epoch 0 and 3 epochs
    assert not (out / "expert.json").exists()  # --episodes 0 --starts 0: only these
    capsys.readouterr()
    assert main(["bench", "expert", "--table", str(out)]) == 0
    row = capsys.readouterr().out.splitlines()[-1]
    assert "rollout K 4, h 8" in row and f"{s['shares']['target']:.2f}" in row
    # each denoised episode is kept as it finishes: a rerun reuses it, other settings are refused
    kept = [p for p in (out / "denoised").glob("*.json") if p.name != "settings.json"]
    assert len(kept) == 1
    kept[0].write_text(json.dumps({**json.loads(kept[0].read_text()), "denoised_return": 1e5}))
    again = ["bench", "expert", "--config", "configs/hopper.yaml", "--set",
             "env.max_episode_steps=40", "--set", "search.rollout_steps=8", "--episodes", "0",
             "--starts", "0", "--expert-seeds", "3", "--denoised-episodes", "1", "--out", str(out)]
    assert main(again + ["--set", "search.num_actions=4"]) == 0
    assert json.loads((out / "learnability.json").read_text())["denoised"]["b"] == 1e5
    capsys.readouterr()
    assert main(again + ["--set", "search.num_actions=5"]) == 2
    assert "holds results made with other settings" in capsys.readouterr().err


def test_bench_expert_learnability_refuses_one_seed(tmp_path, capsys):
    rc = main(["bench", "expert", "--config", "configs/hopper.yaml", "--learnability", "5",
               "--expert-seeds", "1", "--out", str(tmp_path / "x")])
    assert rc == 2
    assert "--expert-seeds = 1" in capsys.readouterr().err


def test_a_perturbed_state_is_a_nearby_state_of_the_same_step(hopper):
    env, policy, states = hopper
    s = states[30]
    p = env.perturbed(s, 1e-3, np.random.default_rng(0))
    assert p.steps == s.steps
    assert 0 < np.abs(p.obs - s.obs).max() < 0.05
    assert np.array_equal(env.restore(p), p.obs)
    again = env.perturbed(s, 1e-3, np.random.default_rng(0))
    assert np.array_equal(again.physics, p.physics)
    # an expert that is a smooth function of the state stays systematic in its neighbourhood
    seeds = [[j for j in range(3)] for _ in states[:20]]
    d = deviations(env, policy.numpy(), _fixed_offset(policy), states[:20], seeds, perturb=1e-3)
    assert 0.8 < systematic_share(d["taken"]) <= 1.0 + 1e-9


def test_the_neighbourhood_expert_searches_a_copy_and_carries_its_deviation_back(hopper):
    env, policy, states = hopper
    fast = policy.numpy()
    s = states[30]
    seen = []

    def policy_itself(env, state, seed):  # no deviation, wherever it is asked
        seen.append(state)
        m = fast.mean(env.restore(state))
        return ExpertChoice(m, m, 3)

    near = in_neighbourhood(policy_itself, fast, 1e-2)
    c = near(env, s, 5)
    # it was asked at a copy, not at the state; its zero deviation is the mean at the state
    assert not np.array_equal(seen[-1].physics, s.physics) and seen[-1].steps == s.steps
    assert np.abs(fast.mean(seen[-1].obs) - fast.mean(s.obs)).max() > 1e-4
    assert np.allclose(c.target, fast.mean(s.obs), atol=1e-12) and c.env_steps == 3
    assert np.array_equal(seen[-1].physics, env.perturbed(s, 1e-2,
                                                          np.random.default_rng([5, 7])).physics)
    # a deviation that is a function of the state survives a hair's change of it
    fixed = _fixed_offset(policy)
    assert np.allclose(in_neighbourhood(fixed, fast, 1e-9)(env, s, 1).target,
                       fixed(env, s, 0).target, atol=1e-6)
    with pytest.raises(ValueError, match="scale 0"):
        in_neighbourhood(fixed, fast, 0)


def _small_bench(out, *flags) -> list[str]:
    """``bench expert``'s learnability measurements on 40-step Hopper with a 4 x 4 search."""
    return ["bench", "expert", "--config", "configs/hopper.yaml",
            "--set", "env.max_episode_steps=40", "--set", "search.num_actions=4",
            "--set", "search.rollout_steps=4", "--episodes", "0", "--starts", "0",
            *flags, "--out", str(out)]


def test_the_distillation_keeps_its_episodes_and_fits_again_without_searching(tmp_path,
                                                                            capsys):
    out = tmp_path / "d"
    run = _small_bench(out, "--distill-episodes", "2", "--dagger-rounds", "1",
                       "--dagger-episodes", "1", "--student-episodes", "1", "--epochs", "2")
    assert main(run) == 0
    expert = sorted((out / "distill_expert").glob("*.npz"))
    assert [p.stem for p in expert] == ["6000000", "6000001"]
    assert len(list((out / "distill_dagger_0").glob("*.npz"))) == 1
    assert not list(out.rglob("*.tmp*"))  # (episodes and students: whole or absent)
    # each round's student is kept as a policy that loads, and is paired with the mean action
    # on the same resets
    s = json.loads((out / "learnability.json").read_text())["distillation"]
    for r in (0, 1):
        student = Policy.load_sb3(out / f"student_{r}.zip")
        assert student.env_id == "Hopper-v5"
        row = s["rounds"][r]
        assert row["gain"] == pytest.approx(row["student_return"] - s["start_return"])
        assert len(row["student_returns"]) == len(s["start_returns"]) == 1
        # how each episode ended: terminated before T or not, and its length
        assert row["student_terminated"] in (0, 1) and 1 <= row["student_lengths"][0] <= 40
        assert (row["student_return_per_step_up"] == pytest.approx(
            row["student_return"] / row["student_lengths"][0]) if not row["student_terminated"]
            else np.isnan(row["student_return_per_step_up"]))
    # a kept episode is read, not searched again (its return, changed here, is what is reported)
    with np.load(expert[0]) as z:
        kept = dict(z)
    np.savez(expert[0], **{**kept, "episode_return": 1e5})
    assert main(run) == 0
    s = json.loads((out / "learnability.json").read_text())
    assert s["distillation"]["expert_return"] > 1e5 / 2
    capsys.readouterr()
    assert main(run[:-2] + ["--distill-lr", "0", "--out", str(out)]) == 2
    assert "--distill-lr 0: must be > 0" in capsys.readouterr().err
    # kept episodes made before a search setting existed are read while it holds its default
    # (and DAgger episodes that recorded the students' evaluation episodes, which never changed
    # them); more evaluation episodes search nothing again
    made = out / "distill_expert" / "settings.json"
    old = json.loads(made.read_text())
    del old["search"]["smooth_samples"], old["search"]["smooth_scale"]
    made.write_text(json.dumps(old))
    dagger = out / "distill_dagger_0" / "settings.json"
    dagger.write_text(json.dumps({**json.loads(dagger.read_text()), "eval_episodes": 1}))
    kept = {p: p.stat().st_mtime_ns for p in out.rglob("*.npz")}
    assert main(run + ["--student-episodes", "2"]) == 0
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.npz")} == kept
    capsys.readouterr()
    assert main(run + ["--set", "search.smooth_samples=1"]) == 2
    assert "holds results made with other settings" in capsys.readouterr().err


def test_a_student_distilled_from_the_denoised_episodes_never_meets_their_resets(tmp_path,
                                                                                 capsys):
    out = tmp_path / "dn"
    run = _small_bench(out, "--expert-seeds", "2")
    assert main(run + ["--denoised-episodes", "1"]) == 0
    capsys.readouterr()
    assert main(run + ["--distill-from", "denoised"]) == 2  # one episode: nothing held out
    assert "1 denoised episode(s)" in capsys.readouterr().err
    assert main(run + ["--denoised-episodes", "2"]) == 0
    labels = sorted((out / "denoised").glob("*.npz"))
    assert [p.stem for p in labels] == ["3000000_2", "3000001_2"]
    assert main(run + ["--distill-from", "denoised", "--dagger-rounds", "1",
                       "--dagger-episodes", "1", "--student-episodes", "2",
                       "--epochs", "2", "--student-width", "96"]) == 0
    s = json.loads((out / "learnability.json").read_text())["distillation"]
    assert s["expert"] == "denoised" and s["label_seeds"] == 2 and s["expert_episodes"] == 2
    assert s["eval_seeds_from"] == 3000002  # after the resets it was trained on
    rows = [json.loads(p.with_suffix(".json").read_text()) for p in labels]
    assert s["expert_return"] == pytest.approx(np.mean([r["denoised_return"] for r in rows]))
    assert s["rounds"][1]["states"] > s["rounds"][0]["states"]
    assert len(list((out / "distill_denoised_dagger_0").glob("*.npz"))) == 1
    assert "labels averaged over 2 seeds" in (out / "learnability.md").read_text()
    assert s["student_width"] == 96  # and each student is kept at that width
    assert Policy.load_sb3(out / "student_1.zip").torch.net_arch["pi"] == [96, 96]
    capsys.readouterr()
    assert main(run + ["--distill-from", "denoised", "--student-width", "8"]) == 2
    assert "width of 8" in capsys.readouterr().err
    # labels searched in the state's neighbourhood are other labels: not mixed with these
    assert main(run + ["--denoised-episodes", "2", "--perturb", "1e-3"]) == 2
    assert "other settings" in capsys.readouterr().err
    near = tmp_path / "near"
    assert main(_small_bench(near, "--expert-seeds", "2", "--denoised-episodes", "2",
                             "--perturb", "1e-3")) == 0
    again = np.load(near / "denoised" / "3000001_2.npz")
    exact = np.load(labels[1])
    assert again["obs"].shape[1] == exact["obs"].shape[1]
    assert not np.allclose(again["targets"], exact["targets"], atol=1e-6)
    assert "N(0, 0.001^2)" in (near / "learnability.md").read_text()
    # a residual student of every label kept here: the denoised episodes and the DAgger round's
    capsys.readouterr()
    kept = run + ["--distill-from", "kept", "--student-episodes", "2", "--epochs", "2",
                  "--residuals", "2", "--student-width", "8", "--distill-lr", "1e-3"]
    assert main(kept + ["--dagger-rounds", "1"]) == 2
    assert "--dagger-rounds 1" in capsys.readouterr().err
    assert main(kept) == 0
    s = json.loads((out / "learnability.json").read_text())["distillation"]
    dagger = sum(len(np.load(p)["obs"]) for p in (out / "distill_denoised_dagger_0").glob("*.npz"))
    assert s["kept_rounds"] == [{"folder": "distill_denoised_dagger_0", "episodes": 1,
                                 "states": dagger}]
    assert s["rounds"][0]["states"] == len(np.load(labels[0])["obs"]) + dagger
    assert s["residuals"] == 2 and s["student_width"] == 8 and len(s["rounds"]) == 1
    assert Policy.load_sb3(out / "student_0.zip").torch.net_arch["pi"] == [64 + 2 * 8] * 2
    assert "2 residual networks of 8 units" in (out / "learnability.md").read_text()
    unscaled = s["rounds"][0]["student_returns"]
    # the same student with its correction scaled, each scale tried on resets of their own
    assert main(kept + ["--residual-scales", "0"]) == 2
    assert "--residual-scales 0: must be > 0" in capsys.readouterr().err
    assert main(_small_bench(out, "--distill-from", "kept", "--residual-scales", "2")) == 2
    assert "give --residuals N" in capsys.readouterr().err
    assert main(kept + ["--residual-scales", "1", "3", "--scale-episodes", "2"]) == 0
    r = json.loads((out / "learnability.json").read_text())["distillation"]["rounds"][0]
    assert [t["scale"] for t in r["selection"]] == [1.0, 3.0]
    assert all(len(t["returns"]) == 2 for t in r["selection"])
    assert r["scale"] == max(r["selection"], key=lambda t: t["return"])["scale"]
    assert r["unscaled_returns"] == unscaled  # (the same fit; only the step differs)
    if r["scale"] == 1.0:
        assert r["student_returns"] == unscaled
    assert "correction scaled" in (out / "learnability.md").read_text()
    # the same student with each label's error weighted by its action spread, the spreads
    # kept beside each label file and read back by a rerun
    assert main(kept + ["--weight-clip", "0"]) == 2
    assert "--weight-clip = 0" in capsys.readouterr().err
    assert main(_small_bench(out, "--learnability", "2", "--weigh-by", "spread")) == 2
    assert "weighs a student's labels" in capsys.readouterr().err
    assert main(kept + ["--weigh-by", "spread", "--spread-candidates", "4"]) == 0
    kept_spreads = sorted(out.glob("*/*.spread_K4.npy"))
    assert [p.parent.name for p in kept_spreads] == ["denoised", "denoised",
                                                     "distill_denoised_dagger_0"]
    assert all(np.load(p).shape == (len(np.load(p.with_name(p.name.split(".")[0] + ".npz"))
                                        ["obs"]),) for p in kept_spreads)
    w = json.loads((out / "learnability.json").read_text())["distillation"]
    assert w["weighting"] == {"by": "spread", "candidates": 4, "clip": 5.0}
    assert w["spread_scale"] > 0 and np.isfinite(w["rounds"][0]["plain_held_out_error"])
    assert "weighted by its action spread" in (out / "learnability.md").read_text()
    made = [p.stat().st_mtime_ns for p in kept_spreads]
    capsys.readouterr()
    assert main(kept + ["--weigh-by", "spread", "--spread-candidates", "4"]) == 0
    assert "action spreads of" not in capsys.readouterr().out
    assert [p.stat().st_mtime_ns for p in kept_spreads] == made
    # a round whose labels came from another expert is refused, not mixed in
    made = out / "distill_denoised_dagger_0" / "settings.json"
    made.write_text(json.dumps({**json.loads(made.read_text()), "perturb": 1e-3}))
    capsys.readouterr()
    assert main(kept) == 2
    assert "labels of another expert" in capsys.readouterr().err
    assert main(_small_bench(near, "--expert-seeds", "2", "--perturb", "1e-3", "--distill-from",
                             "kept")) == 2
    assert "no DAgger round's labels" in capsys.readouterr().err


def test_bench_expert_rescue_keeps_each_episode_and_reports_the_paired_counts(tmp_path, capsys):
    out = tmp_path / "r"
    run = _small_bench(out, "--expert-seeds", "2", "--rescue", "3", "--rescue-episodes", "2")
    assert main(run) == 0
    s = json.loads((out / "learnability.json").read_text())["rescue"]
    assert s["episodes"] == 2 and 0 <= s["ends"] <= 2 and s["notice"] == 3
    assert s["control_scale"] == 1e-3 and s["actor"] == "the policy"
    assert s["expert_only"] + s["control_only"] <= s["ends"] and 0 <= s["p"] <= 1
    assert sorted(p.stem for p in (out / "rescue_3").glob("62*.json")) == ["6200000", "6200001"]
    assert "Rescue (the policy)" in (out / "learnability.md").read_text()
    capsys.readouterr()
    assert main(run + ["--rescue-actor", str(tmp_path / "none.zip")]) == 2
    err = capsys.readouterr().err
    assert "--rescue-actor" in err and "no such file" in err
