"""Figure 2's finals on fresh episodes (``studies/fresh.py``): files read back, not run again;
a file of other episodes refused; the start paired with each final by episode."""

from __future__ import annotations

import json

import numpy as np
import pytest

from polish_dist.errors import PolishError
from polish_dist.studies.figure2 import LABELS
from polish_dist.studies.fresh import (Episodes, FreshSpec, fresh_returns, fresh_table,
                                       paired, start_returns, write_returns)


def _file(path, returns, episodes=None, seed=6_000_000, T=1000):
    write_returns(path, {"policy": "p", "env": "Hopper-v5", "T": T, "actions": "mean action",
                         "seeds_from": seed, "episodes": episodes or len(returns),
                         "returns": list(returns)})


def _episodes(returns, lengths=None):
    return Episodes(np.asarray(returns, dtype=float),
                    None if lengths is None else np.asarray(lengths), 1000)


def test_a_written_file_is_read_back_and_one_of_other_episodes_is_refused(tmp_path):
    spec = FreshSpec(3, horizon=1000)
    path = tmp_path / "final.json"
    _file(path, [1.0, 2.0, 3.0])
    # read, not run: there is no policy to run
    got = fresh_returns(path, None, "Hopper-v5", spec)
    np.testing.assert_array_equal(got.returns, [1, 2, 3])
    assert got.lengths is None and got.cut_short() is None  # (a file from before lengths)
    assert fresh_returns(tmp_path / "absent.json", None, "Hopper-v5", spec) is None
    for other, named in ((FreshSpec(4, horizon=1000), "where this asks 4 from 6000000"),
                         (FreshSpec(3, seed=7, horizon=1000), "where this asks 3 from 7"),
                         (FreshSpec(3, horizon=200), "at T = 200")):
        with pytest.raises(PolishError, match=named):
            fresh_returns(path, "never-run.zip", "Hopper-v5", other)
    assert json.loads(path.read_text())["returns"] == [1.0, 2.0, 3.0]  # (not overwritten)
    with pytest.raises(PolishError, match="--fresh-episodes 0: must be >= 1"):
        FreshSpec(0)


def test_the_start_is_read_from_its_own_file_or_a_seeds(tmp_path):
    spec = FreshSpec(2)
    _file(tmp_path / "polish" / "seed_3" / "fresh_resets" / "start_6000000.json", [5.0, 6.0])
    np.testing.assert_array_equal(start_returns(tmp_path, None, "Hopper-v5", spec).returns,
                                  [5, 6])
    _file(tmp_path / "fresh_resets" / "start_6000000.json", [7.0, 8.0])
    np.testing.assert_array_equal(start_returns(tmp_path, None, "Hopper-v5", spec).returns,
                                  [7, 8])
    assert start_returns(tmp_path / "other", None, "Hopper-v5", spec) is None


def test_the_table_pairs_each_final_with_the_start_and_compares_methods_over_seeds():
    start = np.array([100.0, 200.0, 300.0, 400.0])
    # seed 0 is the start plus 10 on every episode: +10 with no spread; seed 1 + (0, 20, ...)
    full, one_short = [1000] * 4, [1000, 1000, 310, 1000]
    finals = {("Hopper-v5", "polish"): {0: _episodes(start + 10, full),
                                        1: _episodes(start + np.array([0, 20, 0, 20]), one_short)},
              ("Hopper-v5", "ppo_gated"): {0: _episodes(start - 5), 1: _episodes(start + 5)}}
    q = paired(finals["Hopper-v5", "polish"][1].returns, start)
    assert q.diff == pytest.approx(10) and q.mean == pytest.approx(260)
    assert q.half == pytest.approx(3.182446 * np.sqrt(400 / 3) / 2, rel=1e-5)
    assert paired(start + 10, start).p == 0.0 and paired(start, start).p == 1.0
    table = fresh_table(finals, {"Hopper-v5": _episodes(start, [1000, 90, 1000, 1000])},
                        LABELS, FreshSpec(4))
    assert "| Hopper-v5 | the start | | 250.0 | | 1 | |" in table
    assert "| Hopper-v5 | POLISH t=32 | 2 | 260.0 | 260, 260 | 0, 1 | 0: +10 ± 0 (p = 0);" in table
    assert "| 250.0 | 245, 255 |  | 0: -5 ± 0" in table  # (no lengths kept: no count)
    # over seeds: POLISH 260, 260 against PPO 245, 255 (Welch, as figure 2's finals)
    assert "| Hopper-v5 | 260.0 (2) | PPO + POLISH's validation gate (same real env steps): " \
        "250.0 (2) | +10.0" in table


def test_without_polish_the_tables_compare_the_first_method_run_with_the_others():
    """`--methods dagger ppo_gated`: DAgger is set against the gated PPO, in the finals'
    table and the fresh one, not an empty table under POLISH's name."""
    from polish_dist.studies.figure2 import comparisons_table
    from polish_dist.studies.stats import subject

    assert subject(["ppo_gated", "dagger"], LABELS) == "dagger"
    assert subject(["ppo_gated", "noise", "polish"], LABELS) == "polish"
    rows = [{"env": "Ant-v5", "method": m, "seed": s, "iteration": 15, "eval_return_mean": v}
            for m, vals in (("dagger", (5000.0, 5200.0)), ("ppo_gated", (3700.0, 3800.0)))
            for s, v in enumerate(vals)]
    table = comparisons_table(rows)
    assert table.startswith("DAgger (t=1, aggregated) against each other method")
    assert "| Ant-v5 | 5100.0 (2) | PPO + POLISH's validation gate (same real env steps): " \
        "3750.0 (2) | +1350.0" in table
    start = np.array([100.0, 200.0, 300.0, 400.0])
    finals = {("Ant-v5", "dagger"): {0: _episodes(start + 50), 1: _episodes(start + 70)},
              ("Ant-v5", "ppo_gated"): {0: _episodes(start - 5), 1: _episodes(start + 5)}}
    fresh = fresh_table(finals, {"Ant-v5": _episodes(start)}, LABELS, FreshSpec(4))
    assert "| Ant-v5 | 310.0 (2) | PPO + POLISH's validation gate (same real env steps): " \
        "250.0 (2) | +60.0" in fresh
