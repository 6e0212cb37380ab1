"""Where a study's runs execute: in this process, on a local Dask cluster, or on an existing one.

Both backends run the same two functions of :mod:`~structctl_ros.suite.runs`: one
:func:`~structctl_ros.suite.runs.reference_run` (uncontrolled) per ``(record, scale)`` that
still has a design to run, and one :func:`~structctl_ros.suite.runs.design_run` per pending
``(design, record, scale)``, which takes that reference as its normalizer. On Dask the record
scenarios and designs are scattered once, the reference is a future the design runs depend
on (so it is simulated once, on one worker, and moved to the others), and rows arrive in
completion order.

* ``workers = 0``: in-process, sequential, no Dask.
* ``workers = N >= 1``: a ``dask.distributed.LocalCluster`` of N worker processes with one
  thread each (Dask sets ``OMP_NUM_THREADS=1`` and the like in them), closed afterwards.
* ``scheduler = ADDRESS``: a ``Client`` of an existing scheduler (e.g. ``tcp://host:8786``);
  its workers must import ``structctl_ros`` at this version.
"""
from __future__ import annotations

import contextlib
import logging
from typing import Iterator, Sequence

from ..core.errors import ConfigError
from .runs import RunSpec, design_run, reference_run

__all__ = ["open_backend", "check_backend", "SerialBackend", "DaskBackend", "group_runs"]

#: seconds to wait for an existing scheduler to answer
CONNECT_TIMEOUT_S = 20


def group_runs(pending: Sequence[RunSpec]) -> list[tuple[tuple[str, float], list[RunSpec]]]:
    """Pending runs grouped by ``(record, scale)``, groups in order of first appearance."""
    groups: dict[tuple[str, float], list[RunSpec]] = {}
    for spec in pending:
        groups.setdefault((spec.record, spec.scale), []).append(spec)
    return list(groups.items())


class SerialBackend:
    """Runs everything in this process, in canonical order."""

    n_workers = 1
    address = "in-process"

    def run(self, prepared, pending: Sequence[RunSpec]) -> Iterator[tuple[dict, int]]:
        """Yield ``(row, pid)`` of every pending run."""
        heights = prepared.story_heights_m
        for (record, scale), specs in group_runs(pending):
            scenario = prepared.scenarios[record]
            reference = reference_run(scenario, scale, heights, record)
            for spec in specs:
                yield design_run(scenario, prepared.designs[spec.design], reference, spec, heights)


class DaskBackend:
    """Runs on the workers of a ``dask.distributed.Client``."""

    def __init__(self, client) -> None:
        self.client = client
        self.address = client.scheduler.address
        self.n_workers = len(client.scheduler_info(n_workers=-1)["workers"])

    def run(self, prepared, pending: Sequence[RunSpec]) -> Iterator[tuple[dict, int]]:
        """Yield ``(row, pid)`` of every pending run, in completion order."""
        from dask.distributed import as_completed

        client, heights = self.client, prepared.story_heights_m
        groups = group_runs(pending)
        scenarios = {r: client.scatter(prepared.scenarios[r], hash=False) for r in {rec for (rec, _), _ in groups}}
        designs = {d: None if prepared.designs[d] is None else client.scatter(prepared.designs[d], hash=False)
                   for d in {s.design for _, specs in groups for s in specs}}
        futures = []
        for (record, scale), specs in groups:
            reference = client.submit(reference_run, scenarios[record], scale, heights, record, pure=False)
            futures += [client.submit(design_run, scenarios[record], designs[s.design], reference, s, heights,
                                      pure=False) for s in specs]
        try:
            for future in as_completed(futures):
                yield future.result()
                future.release()
        finally:
            client.cancel(futures)


def check_backend(*, workers: int = 1, scheduler: str | None = None) -> None:
    """Raise ConfigError (fields ``--workers`` / ``--scheduler``) for arguments no backend takes."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ConfigError("--workers", f"expected an integer >= 0 (0: in this process), got {workers!r}",
                          source="argument")
    if scheduler is not None and (not isinstance(scheduler, str) or not scheduler.strip()):
        raise ConfigError("--scheduler", f"expected an address such as tcp://127.0.0.1:8786, got {scheduler!r}",
                          source="argument")


@contextlib.contextmanager
def open_backend(*, workers: int = 1, scheduler: str | None = None):
    """Context manager yielding the backend for ``workers`` / ``scheduler`` (see the module doc).

    Raises
    ------
    ConfigError
        Bad arguments (:func:`check_backend`), or no scheduler answering at ``scheduler``
        (field ``--scheduler``).
    """
    check_backend(workers=workers, scheduler=scheduler)
    if scheduler is None and workers == 0:
        yield SerialBackend()
        return
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise ConfigError("--scheduler", f"no Dask scheduler answered at {scheduler!r} within "
                                             f"{CONNECT_TIMEOUT_S} s: {exc}", source="argument") from None
        with client:
            yield DaskBackend(client)
        return
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield DaskBackend(client)
