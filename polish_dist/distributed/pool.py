"""MCTS workers for search-only jobs (Figure 3, the benchmarks): the driver's actors and
pipeline, without the training loop. The studies use this, not Ray itself.

    with SearchPool(config) as pool:
        ref = pool.put(policy.to_weights(0))
        outcomes, wall = pool.search(ref, tasks, t)
"""

from __future__ import annotations

import ray

from polish_dist.config import Config
from polish_dist.distributed import actors
from polish_dist.distributed.cluster import connect
from polish_dist.distributed.group import ActorGroup
from polish_dist.distributed.pipeline import Progress, SegmentPipeline
from polish_dist.distributed.scheduler import SegmentOutcome, SegmentTask

__all__ = ["SearchPool", "SegmentTask"]


class SearchPool:
    def __init__(self, config: Config, workers: int | None = None, cpus: float | None = None):
        """Connects to Ray (``run.address``, else a local instance of ``run.num_cpus``) and
        starts ``workers`` (default ``run.workers``) MCTS workers, waiting until they are up."""
        c = config.run
        self.started = connect(c.address, c.num_cpus)
        self.workers = actors.mcts_actors(config, workers or c.workers, cpus)
        group = ActorGroup(self.workers, config.fault_tolerance, "MCTS worker")
        group.wait_up()
        self.pipeline = SegmentPipeline(config, group)

    def put(self, weights):
        return ray.put(weights)

    def search(self, weights_ref, tasks: list[SegmentTask], t: int, on_progress=None
               ) -> tuple[list[SegmentOutcome], float]:
        """The tasks' segments, in key order, and the wall-clock they took;
        ``on_progress(done, total)`` as they finish."""
        def on_event(event):
            if on_progress and isinstance(event, Progress):
                on_progress(event.done, event.known)

        return self.pipeline.search(weights_ref, tasks, t, on_event)

    def close(self) -> None:
        if self.started:
            ray.shutdown()
            self.started = False

    def __enter__(self) -> "SearchPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
