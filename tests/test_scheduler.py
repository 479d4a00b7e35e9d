"""How the segment scheduler sizes its calls, and what the actor group decides for a lost or
hung call (no Ray cluster: the rules alone, fed measured times and Ray's exceptions)."""

from dataclasses import replace

import pytest

from polish_dist.config import FaultToleranceConfig
from polish_dist.distributed.group import ActorGroup, InFlight
from polish_dist.distributed.messages import SegmentSummary
from polish_dist.distributed.scheduler import WORKER_WAIT, SegmentScheduler, SegmentTask
from polish_dist.errors import PolishError


def _scheduler(workers=4, queued=40, batch=None):
    group = ActorGroup([object()] * workers, FaultToleranceConfig(max_retries=1), "MCTS worker")
    s = SegmentScheduler(group, None, 1, None, max_in_flight=0, batch=batch)
    s.queue.extend(SegmentTask((0, 0, i), None, i) for i in range(queued))
    return s


SUMMARY = SegmentSummary((0, 0, 0), 1, 0.0, 0.0, 0.0, 0.0, 0.0, 1, 0.1, 0.1, 0.0, 0.0, 1)


def _measured(s, first_end, second_start):
    """Two calls on one worker, the second queued behind the first."""
    first = InFlight([], 0, None, None, 0.0)
    second = InFlight([], 0, None, None, None, behind=first)
    s._measure_gap(first, [replace(SUMMARY, received=first_end - 0.1, finished=first_end)])
    s._measure_gap(second, [replace(SUMMARY, received=second_start,
                                    finished=second_start + 0.1)])


def test_no_batches_until_a_segment_time_is_known_or_while_the_queue_is_short():
    assert _scheduler().batch_size() == 1
    s = _scheduler(workers=4, queued=7)
    s._segment_s, s._gap_s = 0.01, 0.01
    assert s.batch_size() == 1  # 7 // 4: a batch would hold a segment an idle worker could run


def test_a_long_wait_between_calls_makes_batches_that_keep_it_a_small_share():
    s = _scheduler(workers=4, queued=400)
    s._segment_s = 0.25
    _measured(s, first_end=10.0, second_start=10.004)  # the worker waited 4 ms
    assert abs(s._gap_s - 0.004) < 1e-9
    size = s.batch_size()
    assert size == 8  # 4 ms under 0.2% of a call: 2 s of search, 8 segments of 0.25 s
    assert s._gap_s / (size * s._segment_s) <= WORKER_WAIT
    s._segment_s = 5.0  # long segments: one per call
    assert s.batch_size() == 1


def test_batches_never_take_more_than_an_even_share_of_the_queue():
    s = _scheduler(workers=4, queued=12)
    s._segment_s, s._gap_s = 0.001, 0.1
    assert s.batch_size() == 3
    assert _scheduler(workers=4, queued=12, batch=8).batch_size() == 3
    assert _scheduler(workers=4, queued=400, batch=8).batch_size() == 8


def test_a_call_not_queued_behind_another_measures_no_wait():
    s = _scheduler()
    alone = InFlight([], 0, None, None, 0.0)
    s._measure_gap(alone, [replace(SUMMARY, received=5.0, finished=5.1)])
    assert s._gap_s is None


def test_a_segments_summary_carries_its_results_numbers_by_name():
    import dataclasses

    from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
    from polish_dist.algorithm.policy import Policy
    from polish_dist.algorithm.search.settings import SearchConfig
    from polish_dist.algorithm.segments import run_segment

    env = SnapshotEnv("Hopper-v5")
    policy = Policy.create(env.observation_space, env.action_space, "Hopper-v5", seed=0)
    env.reset(seed=0)
    result = run_segment(env.snapshot(), policy, 3, SearchConfig(num_actions=4, simulations=2,
                                                                 guard="return_to_go"), 1,
                         env=env)
    summary = SegmentSummary.of(result, [2, 1, 0], received=5.0)
    assert (summary.key, summary.steps, summary.received) == ((2, 1, 0), len(result), 5.0)
    shared = [f.name for f in dataclasses.fields(SegmentSummary)
              if f.name not in ("key", "steps", "received", "finished", "pid")]
    assert len(shared) == 12
    for name in shared:
        assert getattr(summary, name) == getattr(result, name), name


# ---------------------------------------------------------------------- the group's decisions
def _lost_call(group, keys, worker=1):
    return InFlight([SegmentTask(k, None, 0) for k in keys], worker, None, None, 0.0)


def test_a_call_lost_with_its_worker_runs_again_counted_and_the_worker_is_avoided():
    import time

    from ray.exceptions import RayActorError

    group = ActorGroup([object()] * 3, FaultToleranceConfig(max_retries=1), "MCTS worker")
    call = _lost_call(group, [(0, 0, 0), (0, 0, 1)])
    lost = group._lost(call, RayActorError())
    assert [t.key for t in lost.again] == [(0, 0, 0), (0, 0, 1)]  # in their order
    assert all(t.attempts == 1 for t in lost.again) and lost.worker_lost and not lost.timed_out
    now = time.perf_counter()
    assert group.suspect(1, now) and not group.suspect(0, now)
    # the scheduler's placement prefers the others while it restarts
    s = SegmentScheduler(group, None, 1, None, max_in_flight=0)
    assert min(range(3), key=lambda i: (group.suspect(i, now), len(s.queued[i]), i)) == 0
    # over the budget: the one line that stops the run
    with pytest.raises(PolishError, match="max_retries = 1"):
        group._lost(_lost_call(group, [(0, 0, 0)]), RayActorError())


def test_a_call_that_raised_stops_the_run_with_its_message_and_a_hung_one_restarts_its_worker():
    from ray.exceptions import RayTaskError

    group = ActorGroup([object()] * 2, FaultToleranceConfig(segment_timeout_s=5.0), "MCTS worker")
    raised = RayTaskError("run_segments", "Traceback ...", ValueError("bad start state"))
    with pytest.raises(PolishError, match="segment \\(0, 0, 3\\) failed: ValueError: bad start"):
        group._lost(_lost_call(group, [(0, 0, 3)]), raised)
    restarted = []
    group.restart = restarted.append
    on_time, late = _lost_call(group, [(1, 0, 0)], 0), _lost_call(group, [(1, 0, 1), (1, 0, 2)])
    on_time.started, late.started = 96.0, 90.5  # 5 s a segment: a batch of 2 may take 10 s
    assert group.overdue([on_time, late], now=100.0) == []
    [(call, lost)] = group.overdue([on_time, late], now=101.0)
    assert call is late and restarted == [1] and lost.timed_out and not lost.worker_lost
    assert [t.key for t in lost.again] == [(1, 0, 1), (1, 0, 2)]
