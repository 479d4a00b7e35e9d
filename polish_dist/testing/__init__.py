"""Fault injection for checking a setup end to end (used by the test suite; usable by anyone who
wants to see what a run does when things go wrong): ``faulty_env`` (an env whose observations
or rewards turn NaN on cue, ``env.id: polish_dist.testing:FaultyHopper-v0``; no Ray) and
``live_faults`` (callbacks that kill, hang or remove the run's actors and nodes; Ray, imported
only when one of them is asked for)."""

from polish_dist.testing.faulty_env import FaultyHopper

LIVE_FAULTS = ("SignalBusyWorker", "KillRolloutWorker", "KillLearner", "RemoveBusyNode",
               "FaultSchedule", "KillAtPhase",
               "RandomKills")
__all__ = ["FaultyHopper", *LIVE_FAULTS]


def __getattr__(name: str):
    if name in LIVE_FAULTS:
        from polish_dist.testing import live_faults

        return getattr(live_faults, name)
    raise AttributeError(f"module 'polish_dist.testing' has no attribute {name!r}")
