"""Keeping or undoing an update (algorithm/validation.py): what each mode compares, the real
env steps it costs, and the ratchet's rising bar against the paired check's fresh draw."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from polish_dist.algorithm.validation import initial_bar, paired_seed, validate


def _noisy_episodes(quality: dict, calls: list):
    """Episodes whose return is the policy's quality plus luck that depends on the policy and
    the start state (as a brittle deterministic policy's does); each lasts 100 steps."""
    def run(policy, count, seed):
        calls.append((policy, count, seed))
        key = zlib.crc32(str(policy).encode())
        rng = [np.random.default_rng([key, seed + e]) for e in range(count)]
        return [(quality[policy] + 100 * r.standard_normal(), 100) for r in rng]
    return run


def test_paired_runs_both_policies_on_a_fresh_draw_each_iteration():
    calls = []
    run = _noisy_episodes({"old": 1000.0, "new": 1000.0}, calls)
    first = validate("paired", run, "new", "old", 10, 2_000_000, iteration=1, bar=None)
    second = validate("paired", run, "new", "old", 10, 2_000_000, iteration=2, bar=None)
    assert [c[0] for c in calls] == ["new", "old", "new", "old"]
    assert calls[0][2] == calls[1][2] == paired_seed(2_000_000, 1, 10)  # the same draw
    assert calls[2][2] == calls[0][2] + 10  # the next iteration's is disjoint from it
    assert first.env_steps == second.env_steps == 2 * 10 * 100
    assert first.bar is None and first.incumbent != second.incumbent


def test_a_candidate_equal_to_the_policy_is_kept_and_scores_the_same():
    def run(policy, count, seed):  # the same policy: the same returns on the same episodes
        return [(float(seed + e), 7) for e in range(count)]
    verdict = validate("paired", run, "same", "same", 5, 100, iteration=3, bar=None)
    assert verdict.kept and verdict.candidate == verdict.incumbent


def test_ratchet_runs_the_fixed_episodes_and_raises_its_bar_only_on_a_kept_update():
    calls = []
    run = _noisy_episodes({"a": 1000.0, "b": 1000.0, "c": 1000.0}, calls)
    bar, steps = initial_bar("ratchet", run, "a", 10, 2_000_000)
    assert steps == 1000 and calls[0] == ("a", 10, 2_000_000)
    v = validate("ratchet", run, "b", "a", 10, 2_000_000, iteration=1, bar=bar)
    assert calls[-1] == ("b", 10, 2_000_000) and v.env_steps == 1000
    assert v.bar == (v.candidate if v.kept else bar) and v.incumbent == bar
    assert initial_bar("paired", run, "a", 10, 2_000_000) == (None, 0)


@pytest.mark.parametrize("mode", ["ratchet", "paired"])
def test_only_the_ratchet_stops_keeping_updates_that_change_nothing_real(mode):
    # 60 candidates, each as good as the policy in use: a check that doesn't ratchet keeps
    # about half of them all along; the ratchet's bar climbs with every lucky draw, so after
    # the first few it keeps almost none.
    quality = {i: 1000.0 for i in range(61)}
    run = _noisy_episodes(quality, [])
    incumbent = 0
    bar, _ = initial_bar(mode, run, incumbent, 10, 2_000_000)
    kept = []
    for it in range(1, 61):
        v = validate(mode, run, it, incumbent, 10, 2_000_000, it, bar)
        bar = v.bar
        kept.append(v.kept)
        if v.kept:
            incumbent = it
    late = np.mean(kept[30:])
    if mode == "paired":
        assert 0.3 <= late <= 0.7, kept
    else:
        assert late <= 0.1, kept


def test_an_unknown_mode_is_refused():
    with pytest.raises(ValueError, match="validation mode 'best'"):
        validate("best", lambda *a: [], "a", "b", 1, 0, 1, None)
