"""The 32-worker wall-clock model (studies/cluster_model.py) on metrics written by hand: what
it adds up, what it divides over the workers, and what it leaves out."""

from __future__ import annotations

import json

import pytest

from polish_dist.config import dump_config, from_dict
from polish_dist.studies.cluster_model import compare, polish_seconds, ppo_seconds


def _write(logdir, rows, config=None):
    logdir.mkdir(parents=True)
    (logdir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    if config is not None:
        (logdir / "config.yaml").write_text(dump_config(config))


def _polish(tmp_path):
    cfg = from_dict({"validation": {"mode": "paired", "episodes": 20}})
    it = {"iteration": 1, "segments/seconds": [4.0, 4.0, 4.0], "segments/release": [0.0, 1.0, 2.0],
          "time/train_s": 0.5, "time/broadcast_s": 0.1, "time/validation_s": 8.0,
          "env_steps/validation": 20_000, "time/ray_overhead_s": 0.2,
          "eval/return_mean": 10.0, "time/eval_s": 99.0}
    _write(tmp_path / "polish", [{"iteration": 0, "eval/return_mean": 5.0}, it,
                                 {**it, "iteration": 2, "eval/return_mean": 12.0}], cfg)
    return tmp_path / "polish"


def test_polish_on_one_worker_is_the_sum_of_its_parts_and_on_many_the_last_release(tmp_path):
    logdir = _polish(tmp_path)
    one = polish_seconds(logdir, 1)
    # one worker: 12 s of segments, training, broadcast, all 40 validation episodes as
    # measured, the measured Ray overhead; no eval
    assert one[-1] == (2, pytest.approx(2 * (12.0 + 0.5 + 0.1 + 8.0 + 0.2)))
    many = polish_seconds(logdir, 32)
    # 32 workers: the last segment released at 2 s ends at 6 s; 40 episodes in 2 rounds, each
    # as long as a whole T = 1000-step episode at the measured 0.4 ms a step (the episodes
    # averaged 500 steps: a round is as long as its longest, at most T)
    assert many[-1] == (2, pytest.approx(2 * (6.0 + 0.5 + 0.1 + 2 * 1000 * 8.0 / 20_000 + 0.2)))


def test_ppo_divides_its_rollouts_and_not_its_updates(tmp_path):
    _write(tmp_path / "ppo", [
        {"iteration": 0, "eval/return_mean": 5.0},
        {"iteration": 4, "time/ppo_rollout_s": 32.0, "time/ppo_update_s": 4.0,
         "env_steps/real_total": 8192, "eval/return_mean": 20.0},
        {"iteration": 8, "time/ppo_rollout_s": 64.0, "time/ppo_update_s": 8.0,
         "env_steps/real_total": 16384, "eval/return_mean": 30.0}])
    assert ppo_seconds(tmp_path / "ppo", 32) == [(0, 0.0, 5.0), (8192, 5.0, 20.0),
                                                 (16384, 10.0, 30.0)]
    # POLISH ends at 2 x (6 + 0.6 + 0.8 + 0.2) = 15.2 s on 32 workers, PPO at 10 s: both are
    # compared at 10 s, POLISH with its first iteration's evaluation (7.6 s), PPO its last
    c = compare(_polish(tmp_path), tmp_path / "ppo", 32)
    assert c["polish_s"] == pytest.approx(15.2) and c["ppo_s"] == pytest.approx(10.0)
    assert c["common_s"] == pytest.approx(10.0) and c["polish_return"] == 10.0
    assert c["ppo_steps_within"] == 16384 and c["ppo_return_within"] == 30.0
    # one worker: POLISH takes 41.6 s, by when PPO (36 s, then 72 s) had made its first 8192
    c = compare(tmp_path / "polish", tmp_path / "ppo", 1)
    assert c["common_s"] == pytest.approx(41.6) and c["polish_return"] == 12.0
    assert c["ppo_steps_within"] == 8192 and c["ppo_return_within"] == 20.0
