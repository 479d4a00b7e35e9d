"""polish-dist bench step: the search's update against noise of the same size, scale by scale."""

import csv
import json

import pytest

from polish_dist.cli import main

# the README's first command's weak policy and expert, one rollout of 200 steps
SMALL = ["--config", "configs/smoke.yaml", "--set", "algo.rollouts=1"]


def test_step_study_pairs_every_trained_policy_with_the_untrained_one(tmp_path, capsys):
    out = tmp_path / "step"
    rc = main(["bench", "step", *SMALL, "--scales", "0", "4", "--epochs", "10", "--draws", "1",
               "--noise-draws", "1", "--episodes", "4", "--out", str(out)])
    assert rc == 0
    s = json.loads((out / "step.json").read_text())
    assert len(s["base_returns"]) == 4
    by = {(r["kind"], r["scale"]): r for r in s["summary"]}
    # the control: a target equal to the policy changes nothing, to the last bit
    for kind in ("search", "flip", "noise"):
        assert by[kind, 0.0]["moved"] == 0.0
        assert by[kind, 0.0]["diff_mean"] == 0.0
    # the noise asks for the search's size of move (measured the same way)
    assert by["noise", 4.0]["shift"] == pytest.approx(by["search", 4.0]["shift"], rel=0.1)
    assert by["search", 4.0]["shift"] > 0.1
    # the sign flip: the same offsets, the other way (same size, opposite direction)
    assert by["flip", 4.0]["shift"] == pytest.approx(by["search", 4.0]["shift"], rel=1e-6)
    assert by["search", 4.0]["diff_mean"] > by["flip", 4.0]["diff_mean"] + 20
    # from this weak policy the search's direction is an improvement, and noise is not one
    # (measured: +89 against +7 at 4x on 40 segments; here 20 segments, 4 episodes)
    assert by["search", 4.0]["diff_mean"] > 20
    assert by["search", 4.0]["diff_mean"] > by["noise", 4.0]["diff_mean"] + 20
    with open(out / "step.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6 and {r["kind"] for r in rows} == {"search", "flip", "noise"}
    assert "| 10 | 4 | search |" in capsys.readouterr().out


@pytest.mark.parametrize("flag,value", [("--draws", "0"), ("--scales", "-1"),
                                        ("--epochs", "0")])
def test_bad_values_are_refused_in_one_line(tmp_path, capsys, flag, value):
    rc = main(["bench", "step", *SMALL, flag, value, "--out", str(tmp_path / "x")])
    assert rc == 2
    err = capsys.readouterr().err
    assert f"{flag} {value}" in err or f"{flag} = {value}" in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()
