"""Ray's own lines kept out of the run's output: its driver-side log records, its workers'
forwarded output (``(MCTSActor pid=...)`` lines) and the raylet's notices (a worker died, ...)
go to ``<logdir>/ray.log`` instead of the terminal, so what a user sees is the run's lines.
``run.ray_output_to_log: false`` (``--ray-output``) leaves them on the terminal as Ray prints them.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

RAY_LOG = "ray.log"
_HANDLER = "ray_print_logs"  # the name Ray gives its printer of workers' output


class RayOutput:
    """While open: Ray's records and its workers' lines appended to ``path``."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._lock = threading.Lock()
        self._file = None
        self._handler: logging.Handler | None = None
        self._printer = None
        self._saved_propagate = True

    def open(self) -> "RayOutput":
        from ray._private import ray_logging
        from ray._private import worker as ray_worker

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "a", buffering=1)
        self._handler = logging.StreamHandler(self._file)
        self._handler.setFormatter(logging.Formatter(
            "%(asctime)s %(levelname)s %(name)s: %(message)s"))
        ray_logger = logging.getLogger("ray")
        ray_logger.addHandler(self._handler)
        self._saved_propagate, ray_logger.propagate = ray_logger.propagate, False
        dispatcher = ray_logging.global_worker_stdstream_dispatcher
        printers = [h for name, h in dispatcher.handlers if name == _HANDLER]
        self._printer = printers[0] if printers else None
        dispatcher.remove_handler(_HANDLER)
        dispatcher.add_handler(_HANDLER, self._write_batch)
        # the raylet's notices (a worker died, ...) are printed by a thread of Ray's that calls
        # this function directly, not through the dispatcher
        self._print_to_stdstream = ray_worker.print_to_stdstream
        ray_worker.print_to_stdstream = lambda data, ignore_prefix=False: self._write_batch(data)
        return self

    def _write_batch(self, data: dict) -> None:
        from ray._private import worker as ray_worker

        name = data.get("actor_name") or data.get("task_name")
        where = f"({name} pid={data.get('pid')}, ip={data.get('ip')})" if name else \
            f"({data.get('pid')}, ip={data.get('ip')})"
        lines = data.get("lines", [])
        if data.get("pid") == "autoscaler":  # its events only, as Ray would print them
            lines = list(ray_worker.filter_autoscaler_events(lines))
        with self._lock:
            if self._file is not None and not self._file.closed:
                for line in lines:
                    self._file.write(f"{where} {line}\n")

    def close(self) -> None:
        from ray._private import ray_logging
        from ray._private import worker as ray_worker

        if self._file is None:
            return
        ray_worker.print_to_stdstream = self._print_to_stdstream
        import ray

        dispatcher = ray_logging.global_worker_stdstream_dispatcher
        dispatcher.remove_handler(_HANDLER)
        if self._printer is not None and ray.is_initialized():  # (a shut down Ray has none)
            dispatcher.add_handler(_HANDLER, self._printer)
        ray_logger = logging.getLogger("ray")
        ray_logger.removeHandler(self._handler)
        ray_logger.propagate = self._saved_propagate
        with self._lock:
            self._file.close()
        self._file = None
