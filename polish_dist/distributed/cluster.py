"""Connecting to Ray: a local instance sized to the machine, a cluster made by ``ray up``, or an
emulated cluster of several nodes on this machine (benchmarks, the soak)."""

from __future__ import annotations

import os
import socket
from contextlib import contextmanager

from polish_dist.errors import PolishError, first_line


def _reachable(address: str, timeout: float = 3.0) -> bool:
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        return True  # not host:port (e.g. "auto"); let Ray resolve it
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            return True
    except OSError:
        return False


def workers_at_our_priority() -> None:
    """Ray starts its worker processes at niceness 15 (``RAY_worker_niceness``): beside any
    other busy process on the machine they get a few percent of a core, and the search, which
    is the run's work, crawls (measured here: one smoke iteration's search 35 s beside one busy
    process, 450 s beside two). An instance this package starts runs them at the driver's own
    priority, unless the user set the variable."""
    os.environ.setdefault("RAY_worker_niceness", "0")


def connect(address: str | None, num_cpus: int | None = None,
            namespace: str = "polish-dist") -> bool:
    """``ray.init`` unless Ray is already initialised; returns True if this call started it.

    ``address`` None (and no RAY_ADDRESS): a local instance with ``num_cpus`` (default: all).
    Otherwise "auto", "host:port" or "ray://host:port" of a running cluster; an address with
    nothing listening fails within seconds instead of waiting on Ray's connection retries.
    """
    import ray

    if ray.is_initialized():
        return False
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address is None:
        # address="local": always a new instance of our own, whatever a stale
        # /tmp/ray/ray_current_cluster from an earlier `ray start` says.
        workers_at_our_priority()
        ray.init(address="local", num_cpus=num_cpus or os.cpu_count(), namespace=namespace,
                 include_dashboard=False, log_to_driver=True, configure_logging=False)
        return True
    target = address.removeprefix("ray://")
    if address != "auto" and not _reachable(target):
        raise PolishError(f"no Ray cluster at --address {address!r}: nothing listens on {target}")
    try:
        ray.init(address=address, namespace=namespace, log_to_driver=True,
                 configure_logging=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        first = first_line(exc)
        raise PolishError(f"can't connect to the Ray cluster at --address {address!r}: "
                          f"{first}") from None
    return True


@contextmanager
def ray_session(address: str | None = None, num_cpus: int | None = None):
    """``connect`` for the length of a block, shutting Ray down after it if this started it
    (the studies' way to Ray: none of them calls ``ray.init`` itself)."""
    import ray

    started = connect(address, num_cpus)
    try:
        yield started
    finally:
        if started:
            ray.shutdown()


def on_cluster(address: str | None) -> bool:
    """Whether the run targets a cluster (whose autoscaler adds CPUs) rather than this machine."""
    return bool(address or os.environ.get("RAY_ADDRESS"))


# Health checks every 0.5 s and a node declared dead after 3 missed ones: a removed node's
# actors restart elsewhere within seconds instead of Ray's default half minute.
FAST_FAILURE_DETECTION = {"health_check_initial_delay_ms": 0, "health_check_period_ms": 500,
                          "health_check_failure_threshold": 3}


@contextmanager
def emulated_cluster(nodes: int, cpus_per_node: int, head_cpus: int = 0,
                     fast_failure_detection: bool = False):
    """A Ray cluster of ``nodes`` worker nodes on this machine (``ray.cluster_utils.Cluster``)
    with this process connected to it: what the speedup benchmark, the soak and the fault
    benchmark run on. Yields (the cluster, its worker nodes); both are shut down after."""
    import ray
    from ray.cluster_utils import Cluster

    workers_at_our_priority()
    head = {"num_cpus": head_cpus}
    if fast_failure_detection:
        head["_system_config"] = FAST_FAILURE_DETECTION
    cluster = Cluster(initialize_head=True, head_node_args=head)
    try:
        workers = [cluster.add_node(num_cpus=cpus_per_node) for _ in range(nodes)]
        cluster.wait_for_nodes()
        ray.init(address=cluster.address)
        yield cluster, workers
    finally:
        ray.shutdown()
        cluster.shutdown()
