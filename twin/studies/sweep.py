"""Sweeps in chunks, on Dask distributed or in this process.

A sweep is cut into chunks, each a batched run (twin/studies/batch.py: one SimBatch stepped by
mujoco.rollout) whose result depends only on its inputs and seeds: a rig's bits in a batch are
its own run's (tests/test_batch.py), whatever else shares the batch. So the chunks can run
anywhere, in any order, and the joined result is the same as one in-process batch's, byte for
byte in the CSV.

``scheduler=None`` runs the chunks here, one after another. ``"tcp://HOST:8786"`` sends them
to a running Dask cluster (``dask scheduler`` and ``dask worker tcp://HOST:8786`` on lab
machines, each with this project installed); ``"local:N"`` starts a LocalCluster of N worker
processes on 127.0.0.1 for this sweep. A worker that dies mid-chunk loses nothing: the
scheduler runs its chunks again elsewhere.
"""

from __future__ import annotations

import contextlib
import math
import socket
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

#: Dask's default scheduler port.
DASK_PORT = 8786


@contextlib.contextmanager
def cluster(scheduler: str | None, threads_per_worker: int = 1) -> Iterator[Any]:
    """A ``distributed.Client`` for ``scheduler`` (see the module's docstring), or None to run
    in this process. A LocalCluster listens on 127.0.0.1 only, dashboard included."""
    if scheduler is None:
        yield None
        return
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise RuntimeError(
            "--scheduler needs Dask distributed: pip install -e '.[cluster]'"
        ) from None
    if scheduler.startswith("local:"):
        workers = scheduler.removeprefix("local:")
        if not workers.isdigit() or int(workers) < 1:
            raise ValueError(
                f"--scheduler {scheduler!r}: give local:N with N a whole number of workers, "
                "e.g. local:2"
            )
        with (
            LocalCluster(
                n_workers=int(workers),
                threads_per_worker=threads_per_worker,
                host="127.0.0.1",
                dashboard_address="127.0.0.1:0",
                processes=True,
            ) as local,
            Client(local) as client,
        ):
            print(f"Dask dashboard: {client.dashboard_link}", file=sys.stderr, flush=True)
            yield client
        return
    if not scheduler.startswith("tcp://"):
        raise ValueError(
            f"--scheduler {scheduler!r}: give tcp://HOST:{DASK_PORT} (a running Dask "
            "scheduler) or local:N (N local workers)"
        )
    try:
        _answers(scheduler)  # a port where nothing listens says so at once, not in 10 s
        client = Client(scheduler, timeout=10)
    except OSError as exc:
        raise RuntimeError(
            f"no Dask scheduler answers at {scheduler} ({exc}); start one with `dask "
            f"scheduler` and workers with `dask worker {scheduler}`"
        ) from None
    with client:
        yield client


def _answers(scheduler: str, timeout: float = 2.0) -> None:
    """Raise OSError unless something accepts a TCP connection at ``scheduler``
    (``tcp://HOST:PORT``) within ``timeout`` seconds. Dask's Client retries a refused
    connection until its own timeout; a plain connect is refused at once."""
    host, _, port = scheduler.removeprefix("tcp://").rpartition(":")
    if not port.isdigit():
        host, port = scheduler.removeprefix("tcp://"), str(DASK_PORT)
    with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
        pass


def workers(client) -> int:
    """How many workers the cluster has now (1 in this process)."""
    return 1 if client is None else max(1, len(client.scheduler_info()["workers"]))


def chunked(items: Sequence, size: int) -> list[Sequence]:
    """``items`` cut into pieces of at most ``size``, in order."""
    return [items[k : k + size] for k in range(0, len(items), size)]


def chunk_size(n: int, client, per_worker: int = 2) -> int:
    """Chunks of about n / (per_worker x workers): a few a worker, for balance and so a lost
    worker costs little."""
    return max(1, math.ceil(n / (per_worker * workers(client))))


def run_chunks(
    client,
    fn: Callable[[Any], Any],
    chunks: Sequence[Any],
    done: Callable[[int, Any], None] | None = None,
) -> list:
    """``fn(chunk)`` for every chunk, results in chunk order; ``done(k, result)`` is called as
    each chunk ``k`` finishes (progress, saving). In this process without a client."""
    if client is None:
        out = []
        for k, chunk in enumerate(chunks):
            out.append(fn(chunk))
            if done is not None:
                done(k, out[-1])
        return out
    from distributed import as_completed

    futures = client.map(fn, chunks, pure=False)
    index = {f.key: k for k, f in enumerate(futures)}
    for future in as_completed(futures):
        if done is not None:
            done(index[future.key], future.result())
    return client.gather(futures)


def _ignore_interrupts() -> None:
    """A local pool's worker leaves Ctrl-C to its parent (no traceback a worker)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def map_jobs(
    client,
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    progress: Callable[[int], None] | None = None,
    processes: int = 2,
    finished: dict | None = None,
) -> list:
    """``fn(job)`` for every job, in job order: one task each on the cluster, or on a pool of
    ``processes`` local processes without a client (for sweeps of whole single runs).
    ``finished`` (a dict) receives each job's index and result as it finishes, so that a
    caller interrupted by Ctrl-C (KeyboardInterrupt, raised here in the caller's process
    only) still has them."""
    finished = {} if finished is None else finished
    if client is None:
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(processes, initializer=_ignore_interrupts)
        try:
            for k, result in enumerate(pool.map(fn, jobs)):
                finished[k] = result
                if progress is not None:
                    progress(1)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        return [finished[k] for k in range(len(jobs))]

    def done(k, result):
        finished[k] = result
        if progress is not None:
            progress(1)

    return run_chunks(client, fn, jobs, done)
