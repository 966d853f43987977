"""Threads for the compiled kernels: chunks of specimens (or tests) on a pool of threads.

The batch kernels of the models and of the critical-state extraction are numba functions compiled with
``nogil=True`` that work on a range ``[start, stop)`` of independent rows (specimens, tests) and write
each row's results into its own slice of preallocated arrays.  :func:`run_chunks` cuts the rows into
chunks and runs the kernel on them from a pool of Python threads: the GIL is released inside the
kernel, so the chunks run on all cores.  Each row is computed by the same compiled code whatever the
chunking, so the results are bit-identical to the one-thread path (tests/test_parallel.py checks this
on seeded programmes).

Threads rather than numba's ``prange``: no threading layer to choose (TBB, OpenMP or numba's workqueue,
which refuses concurrent calls from several threads, e.g. dask workers), no parallel compilation pass
(compile time and the on-disk cache are those of the serial kernel), and the thread count can be set
per call site.

The number of threads is, in order: the innermost :func:`threads` context, :func:`set_threads`, the
environment variable ``TRIAXDS_NUM_THREADS``, the cores this process may run on.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import threading
from concurrent.futures import ThreadPoolExecutor

from .exceptions import TriaxdsError

#: chunks per thread: several, so that a chunk of slow rows (plastic, split increments) does not leave
#: the other threads idle at the end
CHUNKS_PER_THREAD = 4

_setting: int | None = None
_pools: dict[int, ThreadPoolExecutor] = {}
_lock = threading.Lock()


def default_threads() -> int:
    """``TRIAXDS_NUM_THREADS`` if set, else the number of cores this process may run on."""
    env = os.environ.get("TRIAXDS_NUM_THREADS", "").strip()
    if env:
        try:
            n = int(env)
        except ValueError:
            n = 0
        if n >= 1:
            return n
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def get_threads() -> int:
    """Number of threads the kernels use now."""
    return _setting if _setting is not None else default_threads()


def set_threads(n: int | None) -> None:
    """Use ``n`` threads from now on (``None``: back to :func:`default_threads`)."""
    global _setting
    if n is not None:
        n = int(n)
        if n < 1:
            raise TriaxdsError(f"the number of threads must be >= 1, got {n}")
    _setting = n


@contextlib.contextmanager
def threads(n: int | None):
    """Context in which the kernels use ``n`` threads (``threads(1)``: the serial path)."""
    global _setting
    old = _setting
    set_threads(n)
    try:
        yield
    finally:
        _setting = old


def _pool(n: int) -> ThreadPoolExecutor:
    with _lock:
        pool = _pools.get(n)
        if pool is None:
            pool = _pools[n] = ThreadPoolExecutor(max_workers=n, thread_name_prefix="triaxds")
        return pool


def _forget_pools() -> None:  # a forked child (dask, multiprocessing) has none of the parent's threads
    _pools.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pools)


def chunks(n_rows: int, n_threads: int) -> list[tuple[int, int]]:
    """``[start, stop)`` bounds covering ``range(n_rows)`` for ``n_threads`` threads."""
    if n_rows <= 0:
        return []
    k = min(n_rows, max(1, n_threads) * (CHUNKS_PER_THREAD if n_threads > 1 else 1))
    edges = [n_rows * j // k for j in range(k + 1)]
    return [(a, b) for a, b in itertools.pairwise(edges) if b > a]


def run_chunks(kernel, n_rows: int, *args) -> None:
    """Call ``kernel(start, stop, *args)`` over chunks of ``range(n_rows)`` on :func:`get_threads` threads.

    ``kernel`` must be a ``nogil`` numba function whose rows are independent (each writes only its own
    rows of the output arrays in ``args``).  One thread, or one row: a single call in this thread.
    An exception in any chunk is raised here.
    """
    nt = min(get_threads(), n_rows)
    if nt <= 1:
        if n_rows > 0:
            kernel(0, n_rows, *args)
        return
    parts = chunks(n_rows, nt)
    futures = [_pool(nt).submit(kernel, a, b, *args) for a, b in parts]
    for f in futures:
        f.result()


__all__ = ["CHUNKS_PER_THREAD", "chunks", "default_threads", "get_threads", "run_chunks", "set_threads", "threads"]
