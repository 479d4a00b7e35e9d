"""polish-dist bench step: the search's update against noise of the same size, scale by scale."""

import csv
import json

import numpy as np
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


def test_residual_learner_on_the_same_draws_read_back(tmp_path, capsys):
    """The residual learner (the policy frozen, a weighted correction beside it) takes the same
    targets; the draw's rows are searched once and read back by a study of the other learner,
    and a finished study's rows are read back rather than trained again."""
    out = tmp_path / "residual"
    args = ["bench", "step", *SMALL, "--scales", "0", "4", "--draws", "1", "--noise-draws", "1",
            "--episodes", "3", "--epochs", "30", "--learner", "residual", "--residuals", "2",
            "--weigh-by", "spread"]
    assert main([*args, "--out", str(out)]) == 0
    s = json.loads((out / "step.json").read_text())
    assert s["learner"]["learner"] == "residual" and s["learner"]["weigh_by"] == "spread"
    by = {(r["kind"], r["scale"]): r for r in s["summary"]}
    for kind in ("search", "flip", "noise"):  # a target equal to the policy: nothing moves
        assert by[kind, 0.0]["moved"] == 0.0 and by[kind, 0.0]["diff_mean"] == 0.0
    assert by["search", 4.0]["moved"] > 0.05
    rows = {(r["kind"], r["scale"]): r for r in s["rows"]}
    assert rows["search", 0.0]["best_epoch"] == 0  # nothing beats the policy on zero offsets
    assert 1 <= rows["search", 4.0]["best_epoch"] <= 30
    assert rows["search", 4.0]["held_out_best"] < rows["search", 4.0]["held_out_start"]
    draw = out / "draws" / "draw_1.npz"
    z = np.load(draw)
    assert len(z["spread"]) == len(z["obs"]) == len(z["segment"]) and (z["spread"] >= 0).all()
    searched = draw.stat().st_mtime_ns
    # a rerun reads the draw and the finished rows back: the same numbers, nothing searched
    assert main([*args, "--out", str(out)]) == 0
    assert draw.stat().st_mtime_ns == searched
    again = json.loads((out / "step.json").read_text())
    assert again["summary"] == s["summary"]
    assert len((out / "rows.jsonl").read_text().splitlines()) == 6
    # the policy learner on the same draw (the draws folder shared): its own rows
    other = tmp_path / "policy"
    other.mkdir()
    (other / "draws").symlink_to(out / "draws")
    assert main(["bench", "step", *SMALL, "--scales", "4", "--draws", "1", "--noise-draws", "0",
                 "--episodes", "3", "--out", str(other)]) == 0
    assert draw.stat().st_mtime_ns == searched
    p = json.loads((other / "step.json").read_text())
    assert p["learner"]["learner"] == "policy"
    assert {(r["kind"], r["scale"]) for r in p["summary"]} == {("search", 4.0), ("flip", 4.0)}
    # the same search shift: the same rows
    assert p["summary"][0]["shift"] == pytest.approx(by["search", 4.0]["shift"], rel=1e-9)
    # pooled: one training set of both draws (the first read back, the second searched)
    pooled = tmp_path / "pooled"
    pooled.mkdir()
    (pooled / "draws").symlink_to(out / "draws")
    assert main([*args[:10], "2", *args[11:], "--pool", "--out", str(pooled)]) == 0
    assert draw.stat().st_mtime_ns == searched
    q = json.loads((pooled / "step.json").read_text())
    assert q["pooled"] and {r["draw"] for r in q["rows"]} == {0}
    rows2 = len(np.load(out / "draws" / "draw_2.npz")["obs"])
    assert "pooled: %d rows from 2 draws" % (len(z["obs"]) + rows2) in capsys.readouterr().out


def test_a_draw_searched_under_other_settings_is_refused(tmp_path, capsys):
    out = tmp_path / "x"
    base = ["bench", "step", *SMALL, "--scales", "1", "--draws", "1", "--noise-draws", "0",
            "--episodes", "2", "--out", str(out)]
    assert main(base) == 0
    draw = (out / "draws" / "draw_1.npz").read_bytes()
    capsys.readouterr()
    rc = main([*base, "--set", "search.num_actions=4"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "draw_1.npz" in err and "other settings" in err and len(err.strip().splitlines()) == 1
    assert (out / "draws" / "draw_1.npz").read_bytes() == draw  # kept as it was


@pytest.mark.parametrize("flags,named", [
    (["--weigh-by", "spread"], "--weigh-by spread"),
    (["--learner", "residual", "--residuals", "0"], "--residuals = 0"),
    (["--learner", "residual", "--distill-lr", "0"], "--distill-lr 0"),
])
def test_residual_flags_are_checked_in_one_line(tmp_path, capsys, flags, named):
    rc = main(["bench", "step", *SMALL, *flags, "--out", str(tmp_path / "x")])
    assert rc == 2
    err = capsys.readouterr().err
    assert named in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()
