"""A rollout streams its start states in groups when they come faster than
scheduling.stream_interval_s (that the run is then the reference loop's is one case of
tests/test_run.py's equality test)."""

import numpy as np

from polish_dist.algorithm.policy import Policy
from polish_dist.distributed import actors
from polish_dist.distributed.messages import RolloutSummary, StartsReached


def stream_items(ray, config, interval_s):
    actor = actors.rollout_actors(config, 1)[0]
    try:
        from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv

        env = SnapshotEnv(config.env.id)
        policy = Policy.create(env.observation_space, env.action_space, config.env.id, seed=0)
        weights = ray.put(policy.to_weights(0))
        return [ray.get(ref) for ref in actor.rollout_stream.remote(weights, 1, 7, interval_s)]
    finally:
        ray.kill(actor)


def test_start_states_travel_in_groups_and_arrive_all_in_order(ray_local, tiny):
    config = tiny()  # T = 40: at t = 1 up to 40 start states
    alone = stream_items(ray_local, config, 0.0)
    grouped = stream_items(ray_local, config, 60.0)  # everything after s_0 waits for the end
    assert isinstance(alone[-1], RolloutSummary) and isinstance(grouped[-1], RolloutSummary)
    assert all(isinstance(i, StartsReached) and len(i.starts) == 1 for i in alone[:-1])
    assert [len(i.starts) for i in grouped[:-1]] == [1, len(alone) - 2]  # s_0 goes out at once
    a = [s for i in alone[:-1] for s in i.starts]
    b = [s for i in grouped[:-1] for s in i.starts]
    assert [s.index for s in a] == [s.index for s in b] == list(range(len(a)))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.snapshot.physics, y.snapshot.physics)
    assert alone[-1].length == grouped[-1].length
