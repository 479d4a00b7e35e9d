"""What travels between the roles, as types: a rollout's stream items and summary, a finished
segment's summary and where its full data is (that goes straight from its MCTS worker to the
learner)."""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass, field

from polish_dist.algorithm.envs.snapshot_env import Snapshot
from polish_dist.algorithm.rollout import Trajectory
from polish_dist.algorithm.segments import SegmentResult

Key = tuple  # (iteration, trajectory, segment)


@dataclass(frozen=True)
class StartReached:
    """A rollout reached the start state ``index`` (s_0, s_t, ...): its segment can start."""

    index: int
    snapshot: Snapshot


@dataclass(frozen=True)
class StartsReached:
    """Start states reached in quick succession, sent as one stream item (at t = 1 the rollout
    reaches one per step, and a stream item costs Ray ~0.5 ms: more than the step)."""

    starts: tuple[StartReached, ...]


@dataclass
class RolloutSummary:
    """A finished rollout: its numbers, and the trajectory without its start states (the
    learner's value and PPO rows)."""

    episode_return: float
    length: int
    terminated: bool
    seconds: float
    policy_version: int  # the version of the weights that rolled it out (their fit's iteration)
    start_times: list[float] = field(default_factory=list)  # when each start was reached
    data: Trajectory | None = None

    @classmethod
    def of(cls, traj: Trajectory, policy_version: int) -> "RolloutSummary":
        return cls(traj.episode_return, traj.length, traj.terminated, traj.seconds,
                   policy_version, list(traj.start_times), dataclasses.replace(traj, starts=[]))


@dataclass(frozen=True)
class LearnerRestarted:
    """The learner's answer to a call meant for an earlier incarnation of it: Ray restarted it
    in between, and its state is the one it was constructed with, not the run's."""


@dataclass(frozen=True)
class SegmentJob:
    """One segment to search: its key, its start snapshot and the seed derived from its key."""

    key: Key
    start: Snapshot
    seed: int


@dataclass(frozen=True)
class SegmentData:
    """Where a finished segment's full data is: item ``index`` of the list of results that its
    call put in the object store (one object per call, however many segments the call
    carried: at t = 1 an object per segment cost Ray more than the search)."""

    ref: object  # ray.ObjectRef of list[SegmentResult]
    index: int


@dataclass(frozen=True)
class SegmentSummary:
    """What the driver reads of a finished segment: its numbers and timing."""

    key: Key
    steps: int
    search_return: float
    policy_return: float  # the sampled policy over the same steps from the same start
    policy_mean_return: float  # its mean action likewise
    kl: float
    segment_advantage: float
    env_steps: int
    seconds: float  # the whole call on the worker
    search_seconds: float
    received: float  # wall-clock time the worker began the call
    finished: float
    pid: int
    # the segment then the mean action to T, and the mean action alone (nan when not measured)
    return_to_go: float = float("nan")
    policy_return_to_go: float = float("nan")
    accepted: bool = True  # the guard kept the search as the segment's target
    guard_env_steps: int = 0  # the simulator steps the guard took

    @classmethod
    def of(cls, result: SegmentResult, key: Key, received: float) -> "SegmentSummary":
        # every field the two share, by name; the rest is what only the worker knows
        own = {"key": tuple(key), "steps": len(result), "received": received,
               "finished": time.time(), "pid": os.getpid()}
        shared = {f.name: getattr(result, f.name) for f in dataclasses.fields(cls)
                  if f.name not in own}
        return cls(**own, **shared)
