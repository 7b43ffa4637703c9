"""Where the chunks of the frontier run: in this process (``frontier.runner=local``) or on a
Dask cluster (``frontier.runner=dask``: the scheduler at ``frontier.scheduler``, or a
``LocalCluster`` of ``frontier.workers`` workers when it is null).

Part of :mod:`stppc.analysis.frontier`. A chunk is computed by
:func:`stppc.analysis.frontier.simulation.run_chunk` from the plain config and its index
alone, so every runner computes the same rows. The workers return their rows; ``on_done``
(in this process, as each chunk finishes) decides what to keep: the stage writes each chunk
through the run store there, so the workers need no access to the results' file system and
the lock holder stays the only writer.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable

from .settings import settings_of
from .simulation import chunk_samples, run_chunk

__all__ = ["dask_client", "run_chunks"]


def dask_client(scheduler: str | None, workers: int, processes: bool):
    """A ``dask.distributed.Client``: connected to ``scheduler``, or to a new
    ``LocalCluster`` of ``workers`` single-threaded workers (``processes`` False: threads of
    this process) that closes with the client, its lifecycle log lines (scheduler, nanny)
    below warnings."""
    # deferred: dask is an optional dependency (the dask extra); only this runner needs it
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        return Client(scheduler)
    # the local cluster's start and stop lines (scheduler, nanny, comms) are not the study's
    logging.getLogger("distributed").setLevel(logging.WARNING)
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=processes,
                           dashboard_address=None)
    client = Client(cluster)
    client._stppc_cluster = cluster  # closed with the client (see run_chunks)
    return client


def run_chunks(cfg: dict, todo: Iterable[int], on_done: Callable, progress=None,
               client=None) -> None:
    """Compute the chunks ``todo`` of the study and call ``on_done(k, rows)`` for each as it
    finishes (chunk order with the local runner, completion order on Dask).

    Parameters
    ----------
    cfg : dict
        The plain frontier stage config (``frontier.runner`` picks the runner).
    todo : iterable of int
        Chunk indices.
    on_done : callable
        ``on_done(k, DataFrame)``; an exception it raises stops the study (pending Dask
        chunks are cancelled).
    progress : object, optional
        ``update(n)`` with the points of each finished chunk.
    client : dask.distributed.Client, optional
        An existing client to use (the runner then neither opens nor closes one).
    """
    s = settings_of(cfg)
    todo = list(todo)

    def done(k, rows):
        on_done(k, rows)
        if progress is not None:
            progress.update(len(chunk_samples(s, k)))

    if s.runner == "local" and client is None:
        for k in todo:
            done(k, run_chunk(cfg, k))
        return
    if not todo:
        return
    # deferred: dask is an optional dependency
    from dask.distributed import as_completed

    own = client is None
    client = dask_client(s.scheduler, s.workers, s.processes) if own else client
    futures = []
    try:
        shared = client.scatter(cfg, broadcast=True)
        # a worker is one thread: the kernel batch runs on it alone (run_chunk)
        futures = [client.submit(run_chunk, shared, k, False,
                                 key=f"frontier-chunk-{k}-{id(todo)}") for k in todo]
        index = {f.key: k for f, k in zip(futures, todo)}
        for fut, rows in as_completed(futures, with_results=True):
            done(index[fut.key], rows)
    finally:
        for f in futures:
            f.cancel()
        if own:
            cluster = getattr(client, "_stppc_cluster", None)
            client.close()
            if cluster is not None:
                cluster.close()
