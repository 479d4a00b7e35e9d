"""PPO continued at its best: under POLISH's validation gate, and with a smaller step; and the
statistics every comparison over seeds carries."""

import io
import json
import pickle
import zipfile
from importlib import metadata

import numpy as np
import pytest
import torch

from polish_dist.cli import main
from polish_dist.errors import PolishError
from polish_dist.metrics import read_metrics
from polish_dist.studies.ppo import GateSpec, continue_ppo, parse_ppo_kwargs
from polish_dist.studies.stats import welch

INIT = "policies/Hopper-v5/ppo.zip"  # (with its VecNormalize statistics)


def _policy_params(zip_path) -> dict:
    with zipfile.ZipFile(zip_path) as zf:
        return torch.load(io.BytesIO(zf.read("policy.pth")), weights_only=False)


def test_a_gate_that_keeps_nothing_hands_back_the_initial_policy_bit_for_bit(tmp_path):
    # z so high no update passes: every update is undone, weights and observation statistics
    # alike, and the validation episodes are counted as real steps
    out = continue_ppo(INIT, "Hopper-v5", tmp_path / "run", timesteps=5000, eval_episodes=2,
                       max_episode_steps=100, gate=GateSpec(episodes=2, z=1e9))
    start, end = _policy_params(INIT), _policy_params(out / "ppo.zip")
    for key in start:
        assert torch.equal(start[key], end[key]), key
    rows = read_metrics(out)
    assert len({r["eval/return_mean"] for r in rows}) == 1  # the same policy every time
    assert [r["iteration"] for r in rows] == [0, 2]  # (an undone update isn't evaluated again)
    run = json.loads((out / "run.json").read_text())
    assert run["gate"]["kept"] == 0 and run["gate"]["checks"] == run["updates"] >= 1
    assert run["gate"]["seed"] == 10_000_000  # seed 0's own draws, as POLISH's gate for seed 0
    # what figure 2 checks before it reads a finished run back
    assert (run["seed"], run["max_episode_steps"]) == (0, 100)
    assert run["eval"] == {"episodes": 2, "seed": 1_000_000}
    assert rows[-1]["env_steps/real_total"] == run["real_env_steps"]
    assert run["real_env_steps"] >= 5000 > run["timesteps"]  # validation paid from the budget
    assert rows[-1]["env_steps/validation"] == run["real_env_steps"] - run["timesteps"]
    with open(INIT.replace(".zip", "_vecnormalize.pkl"), "rb") as f:
        before = pickle.load(f).obs_rms
    with open(out / "ppo_vecnormalize.pkl", "rb") as f:
        after = pickle.load(f).obs_rms
    np.testing.assert_array_equal(before.mean, after.mean)
    np.testing.assert_array_equal(before.var, after.var)


def test_the_gate_keeps_an_update_that_passes(tmp_path, capsys):
    # from the command, with a confirmation and the gate's own first seed
    out = tmp_path / "run"
    assert main(["ppo", "--init", INIT, "--env", "Hopper-v5", "--logdir", str(out),
                 "--timesteps", "5000", "--eval-episodes", "2", "--gate-episodes", "2",
                 "--gate-z=-1e9", "--gate-confirm", "3", "--gate-seed", "5000000"]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["gate"]["kept"] == run["gate"]["checks"] >= 1
    assert run["gate"]["confirm"] == 3 and run["gate"]["seed"] == 5_000_000
    assert run["software"]["packages"]["stable-baselines3"] == metadata.version("stable-baselines3")
    capsys.readouterr()
    for argv, named in ((["--gate-confirm", "3"], "--gate-confirm without a gate"),
                        (["--gate-seed", "1"], "--gate-seed without a gate"),
                        (["--gate-episodes", "2", "--gate-confirm=-1"], "--gate-confirm -1"),
                        (["--gate-episodes", "2", "--gate-seed=-1"], "--gate-seed -1"),
                        (["--gate-episodes", "2", "--gate-every", "0"], "--gate-every 0"),
                        (["--gate-episodes=-2"], "--gate-episodes -2")):
        assert main(["ppo", "--init", INIT, "--env", "Hopper-v5", "--logdir",
                     str(tmp_path / "refused"), "--timesteps", "5000", *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and named in err[0], err
    assert not (tmp_path / "refused").exists()
    # every name metric_keys says gated PPO writes is in every evaluated update's line
    from polish_dist import metric_keys as mk

    rows = read_metrics(out)
    assert len(rows) >= 2
    for r in rows[1:]:
        assert not mk.GATED_PPO_KEYS - set(r), sorted(mk.GATED_PPO_KEYS - set(r))
    start, end = _policy_params(INIT), _policy_params(out / "ppo.zip")
    assert any(not torch.equal(start[k], end[k]) for k in start)


def test_ppo_settings_reach_the_model_and_bad_ones_are_refused(tmp_path, capsys):
    assert main(["ppo", "--init", INIT, "--env", "Hopper-v5", "--logdir", str(tmp_path / "r"),
                 "--timesteps", "2048", "--eval-episodes", "1", "--ppo-set",
                 "learning_rate=3e-5", "--ppo-set", "target_kl=0.01"]) == 0
    run = json.loads((tmp_path / "r" / "run.json").read_text())
    assert run["ppo_kwargs"] == {"learning_rate": 3e-5, "target_kl": 0.01}
    from stable_baselines3 import PPO

    model = PPO.load(tmp_path / "r" / "ppo.zip", device="cpu")
    assert model.learning_rate == 3e-5 and model.target_kl == 0.01
    for bad, needle in [("lr=1", "'lr=1'"), ("learning_rate=fast", "'fast'"),
                        ("n_epochs=0", "n_epochs = '0'")]:
        with pytest.raises(PolishError, match=needle):
            parse_ppo_kwargs([bad])


def test_welch_matches_a_known_case_and_says_what_may_be_claimed():
    # two groups whose Welch statistics are known (scipy.stats.ttest_ind, equal_var=False)
    a, b = [3513.2, 3449.7, 3408.5, 3495.0, 3509.4], [3517.0, 3137.9, 2305.2, 3362.0, 1450.0]
    c = welch(a, b)
    assert c.diff == pytest.approx(np.mean(a) - np.mean(b))
    assert c.p == pytest.approx(0.136, abs=0.002) and not c.established
    assert c.low < 0 < c.high and c.verdict() == "not established (p = 0.136)"
    far = welch([10.0, 10.5, 9.5], [0.0, 0.5, -0.5])
    assert far.established and far.low > 0 and far.verdict().startswith("established")
    assert welch([1.0, 2.0], [3.0]).verdict() == "not tested (n = 2, 1)"


def _block(text: str, start: str) -> str:
    """The lines from the one starting with ``start`` to the next blank line."""
    lines = text.splitlines()
    i = next(i for i, line in enumerate(lines) if line.startswith(start))
    out = []
    for line in lines[i:]:
        if not line.strip() and len(out) > 2:
            break
        out.append(line)
    return "\n".join(out)


def test_the_claims_in_the_docs_are_the_ones_generated_from_the_committed_runs():
    """docs/results.md's comparison table is figure2.md's, and figure2.md's is what the
    figure command makes of the runs under docs/results/figure2_v2 (not typed)."""
    from pathlib import Path

    from polish_dist.studies.figure2 import comparisons_table, finished_runs

    out = Path("docs/results/figure2_v2")
    rows = [r for env in ("Ant-v5", "Hopper-v5", "Walker2d-v5") for r in finished_runs(out, env)]
    generated = comparisons_table(rows)
    head = generated.splitlines()[0]
    assert _block((out / "figure2.md").read_text(), head) == _block(generated, head)
    assert _block(Path("docs/results.md").read_text(), head) == _block(generated, head)
