"""polish-dist bench expert: the expert against the mean action, on whole episodes and segments."""

import csv
import json

import numpy as np
import pytest

from polish_dist.cli import main

SMALL = ["--config", "configs/hopper.yaml", "--set", "env.max_episode_steps=60",
         "--set", "search.num_actions=4", "--set", "search.simulations=0",
         "--set", "search.rollout_steps=8", "--set", "algo.segment_length=20"]


def test_bench_expert_measures_episodes_and_segments(tmp_path, capsys):
    out = tmp_path / "expert"
    rc = main(["bench", "expert", *SMALL, "--episodes", "2", "--starts", "3", "--t", "5", "20",
               "--rollouts", "1", "--out", str(out)])
    assert rc == 0
    s = json.loads((out / "expert.json").read_text())
    assert s["episodes"] == 2 and s["search"]["rollout_steps"] == 8
    with open(out / "expert_episodes.csv") as f:
        episodes = list(csv.DictReader(f))
    assert [int(e["seed"]) for e in episodes] == [3000000, 3000001]
    for e in episodes:
        assert 0 < int(e["expert_length"]) <= 60
        # each step takes K children and h steps of rollout from each (less at a fall or T)
        assert float(e["env_steps_per_step"]) <= 4 * 9 + 1
    with open(out / "expert_segments.csv") as f:
        segments = list(csv.DictReader(f))
    assert sorted({int(r["t"]) for r in segments}) == [5, 20]
    for r in segments:
        # return-to-go: the segment's own reward is part of it
        assert float(r["return_to_go"]) >= float(r["search_return"]) - 1e-9
        assert float(r["rtg_gain"]) == pytest.approx(
            float(r["return_to_go"]) - float(r["mean_action_return_to_go"]))
    assert [g["t"] for g in s["segments"]] == [5, 20]
    assert "return-to-go over the mean action" in capsys.readouterr().out


def test_jobs_do_not_change_the_figures(tmp_path):
    args = ["bench", "expert", *SMALL, "--episodes", "1", "--starts", "2", "--rollouts", "1"]
    assert main(args + ["--out", str(tmp_path / "a"), "--jobs", "1"]) == 0
    assert main(args + ["--out", str(tmp_path / "b"), "--jobs", "2"]) == 0
    a = json.loads((tmp_path / "a" / "expert.json").read_text())
    b = json.loads((tmp_path / "b" / "expert.json").read_text())
    for key in ("expert_return", "mean_action_return", "segments"):
        if key == "segments":
            assert [g["rtg_gain"] for g in a[key]] == [g["rtg_gain"] for g in b[key]]
        else:
            assert a[key] == b[key]


@pytest.mark.parametrize("flag,value", [("--episodes", "-1"), ("--jobs", "0")])
def test_bad_counts_are_refused_in_one_line(tmp_path, capsys, flag, value):
    rc = main(["bench", "expert", *SMALL, flag, value, "--out", str(tmp_path / "x")])
    assert rc == 2
    err = capsys.readouterr().err
    assert f"{flag} = {value}" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_a_bad_search_setting_is_refused_in_one_line(tmp_path, capsys):
    rc = main(["bench", "expert", *SMALL, "--set", "search.rollout_steps=-2",
               "--out", str(tmp_path / "x")])
    assert rc == 2
    assert "search.rollout_steps = -2" in capsys.readouterr().err


def test_table_compares_measured_settings_without_running(tmp_path, capsys):
    out = tmp_path / "e"
    assert main(["bench", "expert", *SMALL, "--episodes", "1", "--starts", "1", "--rollouts",
                 "1", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["bench", "expert", "--table", str(out), str(out / "expert.json")]) == 0
    rows = [l for l in capsys.readouterr().out.splitlines() if l.startswith("| Hopper-v5")]
    assert len(rows) == 2 and "rollout K 4, h 8" in rows[0]
    assert main(["bench", "expert", "--table", str(tmp_path / "nothing")]) == 2


def test_the_interval_is_students_t_for_a_handful_of_episodes():
    from polish_dist.studies.bench_expert import interval

    mean, half = interval([1.0, 3.0])  # std sqrt(2), n = 2: t(0.975, 1) = 12.706
    assert mean == 2.0 and abs(half - 12.706) < 1e-3
    mean, half = interval(np.arange(100.0))  # many: close to the normal 1.96 * se
    assert abs(half / (1.96 * np.arange(100.0).std(ddof=1) / 10) - 1) < 0.02
