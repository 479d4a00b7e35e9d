import pytest
import json

from polish_dist.cli import main


def test_bench_search_runs_and_writes_its_figures(tmp_path, capsys):
    out = tmp_path / "bench.json"
    rc = main(["bench", "search", "--env", "Hopper-v5", "--segment-length", "3", "--segments",
               "1", "--rounds", "1", "--num-actions", "4", "--simulations", "2",
               "--json", str(out)])
    assert rc == 0
    row = json.loads(out.read_text())
    assert {"env", "search_env_steps_per_s", "physics_env_steps_per_s", "ratio", "fast_path",
            "native", "ms_per_step", "env_steps_per_step"} <= set(row)
    assert row["env"] == "Hopper-v5" and row["fast_path"] is True
    assert row["search_env_steps_per_s"] > 0 and row["physics_env_steps_per_s"] > 0
    # the search includes the same physics, so it can't be (much) faster than physics alone
    assert 0 < row["ratio"] < 1.2
    assert "ratio" in capsys.readouterr().out


def test_bench_search_python_loops_say_so(tmp_path, capsys):
    out = tmp_path / "bench.json"
    rc = main(["bench", "search", "--env", "Hopper-v5", "--segment-length", "2", "--segments",
               "1", "--rounds", "1", "--num-actions", "4", "--simulations", "2", "--python",
               "--json", str(out)])
    assert rc == 0
    assert json.loads(out.read_text())["native"] is False
    assert "Python loops" in capsys.readouterr().out


@pytest.mark.parametrize("plain", [False, True])
def test_bench_search_measures_the_rollout_leaves(tmp_path, capsys, plain):
    out = tmp_path / "bench.json"
    rc = main(["bench", "search", "--env", "Hopper-v5", "--segment-length", "2", "--segments",
               "1", "--rounds", "1", "--num-actions", "4", "--simulations", "0",
               "--rollout-steps", "6", "--json", str(out)] + (["--plain-rollouts"] if plain else []))
    assert rc == 0
    row = json.loads(out.read_text())
    assert row["plain_rollouts"] is plain
    # per step taken: K children, each rolled out 6 steps (fewer only at a fall)
    assert 4 < row["env_steps_per_step"] <= 4 * 7
    assert row["rollout_env_steps_per_s"] > 0 and 0 < row["rollout_ratio"] < 1.2
    assert 0 < row["rollout_share"] <= 1.0
    assert ("one by one" if plain else "lockstep") in capsys.readouterr().out
