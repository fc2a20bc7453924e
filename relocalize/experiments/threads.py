"""Worker processes' start-up: one thread per thread pool, quiet logging, Ctrl-C left to the parent.

Every executor that starts processes (:mod:`relocalize.experiments.executors`,
:mod:`relocalize.experiments.ray_executor`) sets its workers up from here, so that a run uses one core
and a Ctrl-C at the terminal ends in one line from the parent, never in a traceback per worker.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
from collections.abc import Iterator, Mapping

#: Thread-pool variables set to 1 in every worker (BLAS, OpenMP, torch, numexpr).
SINGLE_THREAD_ENV: Mapping[str, str] = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "BLIS_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
}


def init_worker() -> None:
    """Worker start-up: one thread for every thread pool the worker may use; quiet logging; no Ctrl-C.

    The worker process belongs to the runner: its log records are dropped (a handler that does
    nothing keeps Python's last-resort stderr handler from interleaving them with the progress bar).
    A failed run's reason is in its row; replay that run alone to see its log. A Ctrl-C at the terminal
    goes to every process of the group; workers ignore it (the runner stops them), so none prints a
    traceback.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked by sigint_deferred
    logging.getLogger().addHandler(logging.NullHandler())
    os.environ.update(SINGLE_THREAD_ENV)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


@contextlib.contextmanager
def single_thread_environment() -> Iterator[None]:
    """Set the thread-pool variables while worker processes start (they read them at start-up)."""
    saved = {k: os.environ.get(k) for k in SINGLE_THREAD_ENV}
    os.environ.update(SINGLE_THREAD_ENV)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextlib.contextmanager
def sigint_deferred() -> Iterator[None]:
    """Hold a Ctrl-C back while this thread starts a worker process, and deliver it afterwards.

    SIGINT is blocked in this thread while the block runs: a spawned process inherits the mask, so a
    Ctrl-C that reaches it while it imports its modules (before :func:`init_worker` ignores SIGINT)
    stays pending instead of printing a traceback. A KeyboardInterrupt is not raised half-way through
    a start either (the new worker would be left without its start-up data): it is raised when the
    block ends. Outside the main thread (where signal handlers cannot be set) this does nothing.
    """
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    received: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, _frame: received.append(signum))
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        signal.signal(signal.SIGINT, previous)
        if received:
            if callable(previous):
                previous(signal.SIGINT, None)  # Python's default handler raises KeyboardInterrupt
            elif previous != signal.SIG_IGN:
                raise KeyboardInterrupt
