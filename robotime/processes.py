"""Worker processes that die with their parent: every process pool robotime starts."""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Callable


class WorkerDied(RuntimeError):
    """A pool's worker process died (killed, or out of memory) before it finished its task."""


def _exit_with_parent(parent: int, initializer: Callable[..., None] | None, initargs: tuple) -> None:
    """Pool initializer: end this worker as soon as the process that started it is gone, so
    that a killed run or study leaves nothing running or writing into its directories (a
    restarted study would otherwise train the same point twice at once); then ``initializer``."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()
    if initializer is not None:
        initializer(*initargs)


def worker_pool(workers: int, initializer: Callable[..., None] | None = None, initargs: tuple[Any, ...] = ()
                ) -> ProcessPoolExecutor:
    """A pool of ``workers`` spawned processes (not forked: a forked child inherits the
    parent's EGL context and JAX runtime and hangs) that exit when this process does."""
    return ProcessPoolExecutor(max(1, workers), mp_context=multiprocessing.get_context("spawn"),
                               initializer=_exit_with_parent, initargs=(os.getpid(), initializer, initargs))
