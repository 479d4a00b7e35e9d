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
