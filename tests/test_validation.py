"""Keeping or undoing an update (algorithm/validation.py): what each mode compares, the real
env steps it costs, and the ratchet's rising bar against the paired check's fresh draw."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from polish_dist.algorithm.validation import initial_bar, paired_seed, paired_test, validate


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


@pytest.mark.parametrize("mode,z,low,high", [("ratchet", 0, 0.0, 0.1), ("paired", 0.0, 0.3, 0.7),
                                              ("paired", 1.0, 0.05, 0.35)])
def test_only_the_ratchet_stops_keeping_updates_that_change_nothing_real(mode, z, low, high):
    # 60 candidates, each as good as the policy in use: a check that doesn't ratchet keeps a
    # steady share of them all along (half at z = 0, about 1 in 6 at z = 1 standard error);
    # the ratchet's bar climbs with every lucky draw, so after the first few it keeps almost
    # none.
    quality = {i: 1000.0 for i in range(61)}
    run = _noisy_episodes(quality, [])
    incumbent = 0
    bar, _ = initial_bar(mode, run, incumbent, 10, 2_000_000)
    kept = []
    for it in range(1, 61):
        v = validate(mode, run, it, incumbent, 10, 2_000_000, it, bar, z)
        bar = v.bar
        kept.append(v.kept)
        if v.kept:
            incumbent = it
    assert low <= np.mean(kept[30:]) <= high, kept


def test_the_paired_test_asks_for_z_standard_errors():
    assert paired_test([1, 2, 3], [1, 2, 3], 1.0)  # no difference, no spread: kept
    assert not paired_test([0, 0, 0], [1, 1, 1], 0.0)
    d = np.array([30.0, -10.0, 20.0, 0.0])  # mean 10, standard error 8.66
    assert paired_test(d, np.zeros(4), 1.09) and not paired_test(d, np.zeros(4), 1.1)


def test_what_the_test_adds_and_what_only_more_episodes_give():
    # A candidate that avoids a fall in 1 episode in 8 (+2000) and takes a new one in 1 in 8
    # (-2000), and is 30 better otherwise: no better on average. z = 1 keeps it less often
    # than z = 0. A candidate whose only change is a rare new fall (1 in 8, -2000; 30 better
    # otherwise) is kept whenever the draw misses its falls, whatever z: only a larger draw
    # sees them.
    rng = np.random.default_rng(0)
    mixed = {0.0: 0, 1.0: 0}
    rare = {(10, 0.0): 0, (10, 1.0): 0, (20, 1.0): 0}
    for _ in range(400):
        u = rng.random(10)
        d = np.select([u < 1 / 8, u > 7 / 8], [-2000.0, 2000.0], 30.0)
        for z in mixed:
            mixed[z] += paired_test(d, np.zeros(10), z)
        for n, z in rare:
            d = np.where(rng.random(n) < 1 / 8, -2000.0, 30.0) + 5 * rng.standard_normal(n)
            rare[n, z] += paired_test(d, np.zeros(n), z)
    assert mixed[1.0] < 0.7 * mixed[0.0], mixed
    assert abs(rare[10, 1.0] - 400 * (7 / 8) ** 10) < 40, rare
    assert rare[20, 1.0] < 0.5 * rare[10, 1.0], rare


def test_a_confirmation_runs_only_for_an_update_about_to_be_kept_on_the_next_seeds():
    calls = []
    run = _noisy_episodes({"old": 1000.0, "good": 1300.0, "bad": 700.0}, calls)
    kept = validate("paired", run, "good", "old", 10, 2_000_000, iteration=2, bar=None,
                    confirm=6)
    first = paired_seed(2_000_000, 2, 16)  # each iteration's block: the draw and its confirmation
    assert calls == [("good", 10, first), ("old", 10, first), ("good", 6, first + 10),
                     ("old", 6, first + 10)]
    assert kept.kept and kept.episodes == 16 and kept.env_steps == 2 * 16 * 100
    calls.clear()
    undone = validate("paired", run, "bad", "old", 10, 2_000_000, iteration=3, bar=None,
                      confirm=6)
    assert calls == [("bad", 10, paired_seed(2_000_000, 3, 16)),
                     ("old", 10, paired_seed(2_000_000, 3, 16))]  # no confirmation paid
    assert not undone.kept and undone.episodes == 10 and undone.env_steps == 2 * 10 * 100
    # no confirmation: the blocks and the verdict are the ones validate always drew
    calls.clear()
    plain = validate("paired", run, "good", "old", 10, 2_000_000, iteration=2, bar=None)
    assert calls[0][2] == paired_seed(2_000_000, 2, 10) and plain.episodes == 10
    with pytest.raises(ValueError, match="ratchet has none"):
        validate("ratchet", run, "good", "old", 10, 2_000_000, iteration=1, bar=0.0, confirm=6)


def test_a_confirmation_undoes_more_of_the_updates_whose_falls_the_draw_missed():
    # A candidate that adds a rare fall (1 episode in 8, -2000) and is 30 better otherwise, and
    # one that is 300 better everywhere: 20 more episodes undo most of the keeps the first 20
    # let through for the first, and keep the second as often.
    def run_for(falls: bool):
        def run(policy, count, seed):
            out = []
            for e in range(count):
                r = np.random.default_rng([seed + e, 7])
                base = 1000.0 + 100 * r.standard_normal()
                if policy == "old":
                    out.append((base, 100))
                elif falls:
                    out.append((base - 2000.0 if r.random() < 1 / 8 else base + 30.0, 100))
                else:
                    out.append((base + 300.0, 100))
            return out
        return run

    counts = {}
    for falls in (True, False):
        for confirm in (0, 20):
            counts[falls, confirm] = sum(
                validate("paired", run_for(falls), "new", "old", 20, 9_000_000, iteration=i,
                         bar=None, confirm=confirm).kept for i in range(300))
    assert counts[True, 20] < 0.5 * counts[True, 0], counts
    assert counts[True, 0] > 0.02 * 300, counts  # (the draw alone lets a share through)
    assert counts[False, 0] == counts[False, 20] == 300, counts
