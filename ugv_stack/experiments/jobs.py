"""Run experiment jobs in spawned worker processes, with a clean Ctrl-C.

:func:`run_jobs` keeps at most ``workers`` jobs in flight (the next job is submitted only when
one finishes, so none waits in the pool's queue where it could no longer be cancelled) and
shares a stop flag with the workers. The workers ignore SIGINT (a Ctrl-C reaches the whole
process group; a worker waiting for its next job would otherwise die with a traceback); on a
KeyboardInterrupt, or when a job fails, the main process sets the flag, cancels the jobs not yet
submitted and waits for the running ones, which see :func:`stop_requested` and end early (each
keeps what it has written), then re-raises.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Sequence
from typing import Any

_STOP = None  # a worker's stop flag (a multiprocessing Event, set by _init_worker)


def stop_requested() -> bool:
    """True in a worker once the main process asked the jobs to stop (False outside one)."""
    return _STOP is not None and _STOP.is_set()


def _init_worker(stop, initializer: Callable | None, initargs: tuple) -> None:
    global _STOP
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _STOP = stop
    if initializer is not None:
        initializer(*initargs)


def run_jobs(
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    workers: int,
    initializer: Callable | None = None,
    initargs: tuple = (),
) -> list[Any]:
    """``[fn(job) for job in jobs]`` in ``min(workers, len(jobs))`` spawned processes.

    ``fn`` must be importable (top level of a module) and can poll :func:`stop_requested`.
    Returns the results in the order of ``jobs``; a job's exception, or a KeyboardInterrupt
    in the main process, stops the other jobs (see the module docstring) and propagates.
    """
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    if not jobs:
        return []
    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    n = min(workers, len(jobs))
    pool = ProcessPoolExecutor(
        max_workers=n,
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(stop, initializer, initargs),
    )
    results: list[Any] = [None] * len(jobs)
    pending: dict = {}
    queued = iter(range(len(jobs)))

    def submit() -> None:
        i = next(queued, None)
        if i is not None:
            pending[pool.submit(fn, jobs[i])] = i

    try:
        # The first n submits start the n workers; they inherit SIGINT ignored from here, so
        # a Ctrl-C while one is still starting up cannot kill it with a traceback.
        main_thread = threading.current_thread() is threading.main_thread()
        old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main_thread else None
        try:
            for _ in range(n):
                submit()
        finally:
            if old is not None:
                signal.signal(signal.SIGINT, old)
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                results[pending.pop(f)] = f.result()
                submit()
    except BaseException:
        stop.set()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return results
