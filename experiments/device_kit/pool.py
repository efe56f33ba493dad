"""The worker processes that share the device, and their prompt stop.

A :class:`~concurrent.futures.ProcessPoolExecutor` shuts down by waiting for its running jobs,
which can take the rest of the deadline, and it offers no public way to end its workers. Its
workers are this process's children, though: a stop terminates every child started since the
pool was made (:func:`multiprocessing.active_children`), including those still starting.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from types import TracebackType
from typing import Any, Self, TypeVar

from experiments.device_kit.jobs import init_worker

T = TypeVar("T")


class WorkerPool:
    """``workers`` spawned processes that run jobs of one kit on one device.

    Used as a context manager: leaving it normally waits for the submitted jobs; leaving it by
    an exception (a stop by Ctrl-C or SIGTERM included) terminates the workers instead. The
    workers are told apart as the children started after the pool was made, so the process
    must start no other children while the pool is in use (a device run starts none).

    Args:
        workers: Processes.
        kit_dir: The kit directory each worker loads.
        device: Torch device of every worker.
        threads: Torch CPU threads per worker.
        initializer: What each worker runs first, with (``kit_dir``, ``device``, ``threads``,
            ``*extra``) (default: :func:`~experiments.device_kit.jobs.init_worker`).
        extra: Further arguments of ``initializer``.
    """

    def __init__(
        self,
        workers: int,
        kit_dir: str,
        device: str,
        threads: int,
        initializer: Callable[..., None] = init_worker,
        extra: tuple[Any, ...] = (),
    ) -> None:
        self._others = set(multiprocessing.active_children())
        self._executor = ProcessPoolExecutor(
            workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=initializer,
            initargs=(kit_dir, device, threads, *extra),
        )

    def submit(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        """Run ``fn(*args)`` in a worker.

        Args:
            fn: A module-level function (the workers unpickle it by its module's name).
            *args: Its arguments.
        """
        return self._executor.submit(fn, *args)

    def stop(self) -> None:
        """Terminate every worker, abandoning its running job; the pending jobs are cancelled."""
        for process in multiprocessing.active_children():
            if process not in self._others:
                process.terminate()
        self._executor.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self._executor.shutdown(wait=True, cancel_futures=True)
        else:
            self.stop()
