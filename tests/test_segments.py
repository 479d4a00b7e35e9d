import pytest

from polish_dist.errors import ConfigError
from polish_dist.algorithm.segments import start_indices


def test_t1_starts_at_every_state():
    assert start_indices(5, 1) == [0, 1, 2, 3, 4]


def test_t4_multiple_of_T():
    # k = ceil(16/4) - 1 = 3: s_0, s_4, s_8, s_12
    assert start_indices(16, 4) == [0, 4, 8, 12]


def test_t32_paper_setting():
    starts = start_indices(1000, 32)
    assert len(starts) == 32  # ceil(1000/32) = 32 segments
    assert starts[0] == 0 and starts[-1] == 31 * 32 == 992


def test_t_equal_T_is_behavioural_cloning():
    assert start_indices(1000, 1000) == [0]


def test_T_not_a_multiple_of_t():
    # k = ceil(10/4) - 1 = 2: the last segment (8..9) is shorter
    assert start_indices(10, 4) == [0, 4, 8]


def test_episode_that_ended_early_uses_its_actual_length():
    assert start_indices(37, 32) == [0, 32]
    assert start_indices(32, 32) == [0]


def test_t_larger_than_trajectory_gives_one_segment():
    assert start_indices(20, 32) == [0]


@pytest.mark.parametrize("t", [0, -3])
def test_bad_t_is_refused(t):
    with pytest.raises(ConfigError, match=f"t = {t}"):
        start_indices(10, t)


def test_one_candidate_reports_no_kl_and_the_line_says_so(weak_hopper_policy):
    """With one candidate (the noise control's search) the visit-count target has no spread:
    its std is the floor, so the KL to it is reported as missing (not a number of the floor's
    making, once 106588), and the iteration's line prints "KL -"; with several it is finite."""
    import math

    from polish_dist import metric_keys as mk
    from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
    from polish_dist.algorithm.policy import Policy
    from polish_dist.algorithm.rollout import rollout
    from polish_dist.algorithm.search.settings import SearchConfig
    from polish_dist.algorithm.segments import run_segment
    from polish_dist.distributed.telemetry import summary_line

    env = SnapshotEnv("Hopper-v5", max_episode_steps=40)
    policy = Policy.load_sb3(weak_hopper_policy).numpy()
    start = rollout(env, policy, 4, 0).starts[0]
    one = run_segment(start, policy, 4, SearchConfig(num_actions=1, simulations=0,
                                                     rollout_steps=0, guard="none"), 0, env=env)
    several = run_segment(start, policy, 4, SearchConfig(num_actions=8, simulations=0,
                                                         rollout_steps=4, guard="none"), 0,
                          env=env)
    assert math.isnan(one.kl) and math.isfinite(several.kl) and several.kl > 0
    row = {"iteration": 1, mk.EVAL_RETURN_MEAN: 10.0, mk.EVAL_RETURN_STD: 1.0,
           mk.ROLLOUT_RETURN_MEAN: 9.0, mk.ROLLOUT_POLICY_VERSION: 0,
           mk.SEARCH_IMPROVEMENT_MEAN: 0.1, mk.SEARCH_KL_MEAN: one.kl, mk.SEARCH_SEGMENTS: 3,
           **{k: 0.5 for k in (mk.TIME_ITERATION_S, mk.TIME_ROLLOUT_S, mk.TIME_SEARCH_S,
                               mk.TIME_TRAIN_S, mk.TIME_BROADCAST_S, mk.TIME_EVAL_S)}}
    assert "  KL -  segments 3" in summary_line(row, 2, 40)
    assert f"  KL {several.kl:.3f}  " in summary_line({**row, mk.SEARCH_KL_MEAN: several.kl},
                                                      2, 40)
