import json

from polish_dist.cli import main


def test_bench_search_runs_and_writes_its_figures(tmp_path, capsys):
    out = tmp_path / "bench.json"
    rc = main(["bench", "search", "--env", "Hopper-v5", "--segment-length", "3", "--segments",
               "1", "--rounds", "1", "--num-actions", "4", "--simulations", "2",
               "--json", str(out)])
    assert rc == 0
    row = json.loads(out.read_text())
    assert set(row) == {"env", "search_env_steps_per_s", "physics_env_steps_per_s", "ratio",
                        "fast_path", "native"}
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
