"""Connecting to Ray: a local instance sized to the machine, or a cluster made by ``ray up``."""

from __future__ import annotations

import os
import socket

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


def on_cluster(address: str | None) -> bool:
    """Whether the run targets a cluster (whose autoscaler adds CPUs) rather than this machine."""
    return bool(address or os.environ.get("RAY_ADDRESS"))
