"""Where the chunks of an experiment run: local processes or a Ray cluster.

Both backends are :class:`concurrent.futures.Executor` s, so an experiment submits
chunk functions and waits on futures the same way whichever runs them. Chunks are
pure functions of their arguments (the scenarios come from the seed, SPEC 8.1), so
the results are identical across backends, and a retried chunk gives the same bytes.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any

__all__ = ["BACKENDS", "RayExecutor", "make_executor"]

BACKENDS = ("local", "ray")


def _one_thread_per_worker() -> None:
    # Set before the workers import numpy: they inherit the environment.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"


class RayExecutor(Executor):
    """An Executor that runs each submitted call as a Ray task.

    Failed tasks (a worker that died, or an exception) are retried ``max_retries``
    times by Ray itself. With ``address=None`` a local Ray cluster is started on this
    machine and shut down with the executor.

    Args:
        address: Ray cluster address (``ray://host:10001`` or ``auto``); None: local.
        max_retries: Retries of a failed task.
        num_cpus: CPUs of the local cluster (None: all).
    """

    def __init__(
        self,
        address: str | None = None,
        max_retries: int = 3,
        num_cpus: int | None = None,
    ) -> None:
        try:
            import ray
        except ImportError:
            raise ValueError(
                "--backend ray: Ray is not installed (pip install 'safin[ray]')"
            ) from None
        self._ray = ray
        self._owns = not ray.is_initialized()
        if self._owns:
            _one_thread_per_worker()
            env = {
                "env_vars": {
                    v: "1" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")
                }
            }
            kwargs: dict[str, Any] = {
                "runtime_env": env,
                "include_dashboard": False,
                "log_to_driver": False,
                "configure_logging": False,
            }
            if address is None:
                kwargs["num_cpus"] = num_cpus
            else:
                kwargs["address"] = address
            ray.init(**kwargs)
        self._max_retries = max_retries
        self._remote: dict[Callable[..., Any], Any] = {}

    def submit(
        self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any
    ) -> Future[Any]:
        """Run ``fn(*args, **kwargs)`` as a Ray task; returns its future."""
        remote = self._remote.get(fn)
        if remote is None:
            remote = self._ray.remote(
                max_retries=self._max_retries, retry_exceptions=True
            )(fn)
            self._remote[fn] = remote
        fut: Future[Any] = remote.remote(*args, **kwargs).future()
        return fut

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Shut the local cluster down (a remote cluster is left running)."""
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()


def make_executor(
    backend: str, jobs: int, address: str | None = None
) -> Executor | None:
    """The executor of a backend; None means run in this process (one local job).

    Args:
        backend: ``local`` or ``ray``.
        jobs: Local worker processes (0: one per core).
        address: Ray cluster address (``ray`` only).
    """
    if backend not in BACKENDS:
        raise ValueError(
            f"--backend: expected one of {', '.join(BACKENDS)}, got {backend!r}"
        )
    if backend == "ray":
        return RayExecutor(address, num_cpus=jobs or None)
    if address is not None:
        raise ValueError("--address: only with --backend ray")
    n = jobs or os.cpu_count() or 1
    if n == 1:
        return None
    _one_thread_per_worker()
    return ProcessPoolExecutor(max_workers=n, mp_context=get_context("spawn"))
