"""Running the points on Dask: a local cluster or a scheduler, the worker plugin, Ctrl-C."""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from pathlib import Path

from cosim.errors import UserError
from cosim.master import Interrupted, interrupts
from cosim.master.child_imports import project_imports_for_new_processes
from cosim.studies.sweep.plan import PlannedPoint

CONNECT_TIMEOUT_S = 30.0
WORKER_WAIT_S = 60.0


# ---------------------------------------------------------------- running on dask
class Cluster:
    """A client on a new LocalCluster of processes, or on the scheduler at ``address``."""

    def __init__(self, address: str | None, workers: int) -> None:
        self.address = address
        self.workers = workers
        self.cluster = None
        self.client = None

    def __enter__(self):
        from distributed import Client, LocalCluster

        if self.address is None:
            # the worker processes never get SIGINT (it is blocked in them): a Ctrl-C (sent to
            # the whole process group) is this process's to handle, which stops the workers'
            # points itself (cosim.studies.sweep.worker.stop_points) and closes the cluster
            with interrupts.kept_from_new_processes(), \
                    project_imports_for_new_processes():
                self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                            processes=True, host="127.0.0.1",
                                            # a free port: None still binds 8787, and a
                                            # second study on the machine then warns on stderr
                                            dashboard_address=":0", silence_logs=logging.ERROR)
                self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(self.address, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as exc:
                raise UserError(f"cannot connect to the dask scheduler at {self.address}: "
                                f"{' '.join(str(exc).split()) or type(exc).__name__}") from None
            try:
                self.client.wait_for_workers(1, timeout=WORKER_WAIT_S)
            except TimeoutError:
                self.client.close()
                raise UserError(f"no dask worker joined the scheduler at {self.address} within "
                                f"{WORKER_WAIT_S:.0f} s") from None
        return self.client

    def __exit__(self, *exc) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()


#: How often the client looks for finished points and for a Ctrl-C [s].
POLL_S = 0.05


def finished_futures(futures: dict) -> Iterator[tuple[object, object]]:
    """(key, future) of each future of ``futures`` (future -> key) as it finishes, in any
    order, popped from ``futures``; between them a Ctrl-C (:mod:`cosim.master.interrupts`,
    deferred by the caller) raises :class:`Interrupted`. What is left in ``futures`` is the
    caller's to cancel (in a ``finally``)."""
    from distributed import as_completed

    finished = as_completed(list(futures))
    while not finished.is_empty():
        if interrupts.requested():
            raise Interrupted("interrupted")
        if not finished.has_ready():
            time.sleep(POLL_S)
            continue
        future = next(finished)
        yield futures.pop(future), future


def local_results(workers: int, tasks: dict, what: str) -> Iterator[tuple[object, object]]:
    """Run each task (key -> (function, *arguments)) on a new local cluster of ``workers``
    processes and yield (key, result) as each finishes, in any order. A task that raises stops
    the study: a :class:`UserError` naming ``what`` (e.g. "a subject"); a Ctrl-C raises
    :class:`Interrupted` between results; either way the tasks left are cancelled."""
    try:
        import distributed  # noqa: F401 - only to say what is missing before anything runs
    except ImportError:
        raise UserError("--dask needs the package distributed (pip install distributed)") from None
    with Cluster(None, workers) as client:
        futures = {client.submit(function, *arguments, pure=False): key
                   for key, (function, *arguments) in tasks.items()}
        try:
            for key, future in finished_futures(futures):
                try:
                    result = future.result()
                except Exception as exc:  # noqa: BLE001 - e.g. a worker died: the study stops
                    raise UserError(f"{what} failed on the Dask cluster: "
                                    f"{' '.join(str(exc).split()) or type(exc).__name__}") from None
                yield key, result
        finally:
            if futures:
                client.cancel(list(futures), force=True)


def run_points(client, points: list[PlannedPoint], plant: Path, controller: Path | None,
               digest: str) -> Iterator[tuple[PlannedPoint, dict[str, object]]]:
    """Submit every point and yield (point, worker row) as they finish (any order).

    Between finished points it looks for a Ctrl-C (:mod:`cosim.master.interrupts`, deferred by
    the caller): then the points still running stop between two steps, the others are
    cancelled, and :class:`Interrupted` is raised. Rows of points stopped so are not yielded
    (status "interrupted": a resumed sweep runs them again)."""
    from cosim.studies.sweep.worker import INTERRUPTED, SweepWorkerPlugin, error_line, run_point

    name = f"cosim-sweep-{digest}"
    plugin = SweepWorkerPlugin(name, (plant.name, plant.read_bytes()),
                               (controller.name, controller.read_bytes()) if controller else None)
    try:
        client.register_plugin(plugin, name=name)
    except Exception as exc:  # noqa: BLE001 - e.g. a worker without this project installed
        raise UserError(f"the dask workers cannot run the sweep: {error_line(exc)}") from None
    futures = {client.submit(run_point, name, p.task, pure=False): p for p in points}
    try:
        for point, future in finished_futures(futures):
            try:
                row = future.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the point failed
                row = {"status": "failed", "error": f"the task failed on the cluster: {error_line(exc)}"}
            if row.get("status") != INTERRUPTED:
                yield point, row
        if interrupts.requested():     # after the last point: still the user's request
            raise Interrupted("interrupted")
    finally:
        if futures:
            _stop_workers(client, name, list(futures))


def _stop_workers(client, plugin_name: str, futures: list) -> None:
    """Cancel ``futures`` and stop the points running on the workers (between two steps)."""
    from cosim.studies.sweep.worker import stop_points

    try:
        client.cancel(futures)
        client.run(stop_points, plugin_name, on_error="ignore")
    except Exception:  # noqa: BLE001 - a worker that is gone has nothing left to stop
        pass


__all__ = ["CONNECT_TIMEOUT_S", "POLL_S", "WORKER_WAIT_S", "Cluster", "finished_futures",
           "local_results", "run_points"]
