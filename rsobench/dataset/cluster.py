"""dask.distributed execution: a LocalCluster by default, or an existing scheduler.

Work is split into chunks; each chunk is one task. Progress is a tqdm bar counting
items (not chunks), with rate and ETA. Ctrl-C cancels what is pending and closes the
cluster; finished chunks stay on disk, so the next run resumes.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Callable, Iterator, Sequence

from tqdm.auto import tqdm

from ..errors import RsobenchError


# The LocalCluster's settings: every task queued on the workers at once (no round trip to
# the scheduler between chunks), and the workers' glibc left to its dynamic mmap threshold:
# dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536, which makes every large temporary array
# an mmap and its page faults; measured here it slowed the Krylov deconvolutions on a
# worker 1.5x (9.5 s against 6.5 s for 320 images of GK-Tikhonov).
LOCAL_CLUSTER_CONFIG = {
    "distributed.scheduler.worker-saturation": float("inf"),
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
}


def cpu_count() -> int:
    """Cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - non-Linux
        return os.cpu_count() or 1


@contextlib.contextmanager
def dask_client(workers: int = 1, scheduler: str | None = None) -> Iterator:
    """A dask.distributed Client on an existing scheduler or a new LocalCluster.

    Parameters
    ----------
    workers : int
        Worker processes of the LocalCluster (one thread each). Ignored with ``scheduler``.
    scheduler : str, optional
        Address of a running scheduler, e.g. ``"tcp://10.0.0.5:8786"``.
    """
    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler) as client:
            yield client
        return
    environ = {name: os.environ.get(name) for name in dask.config.get("distributed.nanny.pre-spawn-environ")}
    try:
        with dask.config.set(LOCAL_CLUSTER_CONFIG):
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",
                silence_logs=logging.ERROR,
            )
    except RuntimeError as exc:
        raise RsobenchError(
            f"could not start {workers} dask worker process(es) ({exc}); worker processes are spawned and "
            "re-import the main module, so a script must call rsobench under `if __name__ == \"__main__\":`"
        ) from exc
    finally:
        _restore_environ(environ)
    try:
        with Client(cluster) as client:
            yield client
    finally:
        cluster.close()


def _restore_environ(saved: dict[str, str | None]) -> None:
    """Undo what dask's nanny wrote into this process's environment before spawning its
    workers (``OMP_NUM_THREADS=1`` and the like), so that what this process starts or
    imports later (torch reads ``OMP_NUM_THREADS`` at import) is not limited by it."""
    for name, value in saved.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


def chunked(items: Sequence, size: int) -> list[list]:
    """Split a sequence into lists of at most ``size`` items."""
    return [list(items[i:i + size]) for i in range(0, len(items), size)]


def run_chunks(client, function: Callable, chunks: list[list], *args,
               description: str, unit: str, total: int | None = None,
               initial: int = 0, progress: bool = True, on_result: Callable | None = None) -> list:
    """Run ``function(chunk, *args)`` for every chunk on the cluster, showing progress.

    Each call must return ``(n_items_done, result)``. Returns the results in completion
    order, or what ``on_result(result)`` returns for each as it arrives (so that a large
    result need not be kept); a finished future is released at once, so its result does
    not stay in the workers' memory. On KeyboardInterrupt the pending futures are
    cancelled and it re-raises.
    """
    from dask.distributed import as_completed

    futures = [client.submit(function, chunk, *args, pure=False) for chunk in chunks]
    results = []
    total = total if total is not None else initial + sum(len(c) for c in chunks)
    bar = tqdm(total=total, initial=initial, desc=description, unit=unit,
               disable=not progress, dynamic_ncols=True, smoothing=0.1)
    try:
        pending = as_completed(futures)
        futures = set(futures)
        for future in pending:
            done, result = future.result()
            futures.discard(future)
            future.release()
            results.append(on_result(result) if on_result is not None else result)
            bar.update(done)
    except BaseException:
        client.cancel(list(futures))
        raise
    finally:
        bar.close()
    return results
