"""Every group of scenarios of a study, in this process or on a Dask ``LocalCluster``.

A group (:func:`cosim.studies.cases.runner.run_group`: scenarios with the same plant) is the
unit of work: one Dask task, or one step of the loop in this process. Each process keeps its FMU
instances across groups (:class:`cosim.studies.cases.runner.Loops`, reset between runs). The
worker processes are started with SIGINT blocked (:func:`cosim.master.interrupts.
kept_from_new_processes`): a Ctrl-C is this process's, which cancels what is left and keeps the
groups that finished. The workers read the FMUs from the folder given (a local cluster shares
this machine's file system). The cluster and its result loop are the sweep's
(:func:`cosim.studies.sweep.cluster.local_results`), as the population's are.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from cosim.master import interrupts
from cosim.studies.cases.runner import ControllerSpec, Loops, Scenario, run_group
from cosim.studies.sweep.cluster import local_results

_WORKER_LOOPS: dict[str, Loops] = {}


def run_group_task(fmu_dir: str, scenarios: Sequence[Scenario],
                   controllers: Sequence[ControllerSpec]) -> list[dict[str, Any]]:
    """The Dask task: :func:`run_group` on this worker's reused FMU instances."""
    loops = _WORKER_LOOPS.get(fmu_dir)
    if loops is None:
        loops = _WORKER_LOOPS[fmu_dir] = Loops(Path(fmu_dir))
    return run_group(scenarios, controllers, loops)


def run_all(groups: Sequence[Sequence[Scenario]], controllers: Sequence[ControllerSpec],
            fmu_dir: Path, *, dask: bool = False, workers: int = 2,
            progress: Callable[[list[dict[str, Any]]], None] | None = None,
            done: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """The entries of every group, in the groups' order. ``done`` (a list) receives the entries
    as groups finish, so a caller keeps them when a Ctrl-C raises :class:`Interrupted`."""
    done = [] if done is None else done
    if not dask:
        loops = Loops(fmu_dir)
        try:
            for group in groups:
                interrupts.check()
                entries = run_group(group, controllers, loops)
                done.extend(entries)
                if progress:
                    progress(entries)
        finally:
            loops.close()
        return done
    finished: dict[int, list[dict[str, Any]]] = {}
    for index, entries in _on_dask(groups, controllers, fmu_dir, workers):
        finished[index] = entries
        done.extend(entries)
        if progress:
            progress(entries)
    return [e for i in sorted(finished) for e in finished[i]]


def _on_dask(groups, controllers, fmu_dir: Path, workers: int):
    fmus = str(Path(fmu_dir).resolve())
    work = {i: (run_group_task, fmus, list(g), list(controllers)) for i, g in enumerate(groups)}
    yield from local_results(workers, work, "a study task")


__all__ = ["run_all", "run_group_task"]
