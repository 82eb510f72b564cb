"""Where the chunks of an experiment run: local processes or a Ray cluster.

Both backends are :class:`concurrent.futures.Executor` s, so an experiment submits
chunk functions and waits on futures the same way whichever runs them. Chunks are
pure functions of their arguments (the scenarios come from the seed, docs/method.md §8.1), so
the results are identical across backends, and a retried chunk gives the same bytes.
"""

from __future__ import annotations

import os
import socket
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any

__all__ = ["BACKENDS", "RAY_CONNECT_TIMEOUT_S", "RayExecutor", "make_executor"]

BACKENDS = ("local", "ray")

RAY_CONNECT_TIMEOUT_S = 30.0
"""How long to wait for a Ray cluster at ``--address`` before giving up
(``SAFIN_RAY_TIMEOUT`` overrides it, in seconds)."""


def _connect_timeout() -> float:
    raw = os.environ.get("SAFIN_RAY_TIMEOUT")
    try:
        return float(raw) if raw else RAY_CONNECT_TIMEOUT_S
    except ValueError:
        return RAY_CONNECT_TIMEOUT_S


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of ``host:port`` or ``ray://host:port``; None for ``auto``."""
    a = address.removeprefix("ray://")
    if a in ("auto", "local") or ":" not in a:
        return None
    host, _, port = a.rpartition(":")
    try:
        return host.strip("[]"), int(port)
    except ValueError:
        raise ValueError(
            f"--address: expected HOST:PORT, ray://HOST:PORT or auto, got {address!r}"
        ) from None


def _probe(address: str, deadline: float) -> None:
    """Fail fast (ValueError) when nothing listens at ``address``."""
    hp = _host_port(address)
    if hp is None:
        return
    try:
        with socket.create_connection(
            hp, timeout=max(0.1, deadline - time.monotonic())
        ):
            pass
    except OSError as exc:
        raise ValueError(
            f"--address {address}: no Ray cluster reachable ({exc.strerror or exc})"
        ) from None


def _ray_init(ray: Any, kwargs: dict[str, Any], address: str, timeout: float) -> None:
    """``ray.init`` with a deadline: it retries an unreachable cluster for minutes.

    It runs in a daemon thread; the calling thread waits at most ``timeout`` seconds
    and stays interruptible (Ctrl-C, SIGTERM).
    """
    failure: list[BaseException] = []

    def target() -> None:
        try:
            ray.init(**kwargs)
        except BaseException as exc:  # noqa: BLE001  (re-raised in the caller's thread)
            failure.append(exc)

    t = threading.Thread(target=target, name="safin-ray-init", daemon=True)
    # Ray's retries log to stderr for as long as they run: keep the one-line error.
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        t.start()
        t.join(timeout)
    finally:
        if t.is_alive():
            # Ray keeps retrying in its own threads until the process exits: leave
            # their stderr on /dev/null and give Python's stderr the real one.
            sys.stderr.flush()
            sys.stderr = open(saved, "w", buffering=1, encoding="utf-8")  # noqa: SIM115
        else:
            os.dup2(saved, 2)
            os.close(saved)
        os.close(devnull)
    if t.is_alive():
        raise ValueError(
            f"--address {address}: no Ray cluster answered within {timeout:.0f} s"
        )
    if failure:
        exc = failure[0]
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise ValueError(
            f"--address {address}: cannot connect to Ray "
            f"({type(exc).__name__}{': ' + first if first else ''})"
        ) from None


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
            env_vars = {v: "1" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
            if os.environ.get("SAFIN_WEIGHTS"):  # --weights: the workers load them too
                env_vars["SAFIN_WEIGHTS"] = os.environ["SAFIN_WEIGHTS"]
            env = {"env_vars": env_vars}
            kwargs: dict[str, Any] = {
                "runtime_env": env,
                "include_dashboard": False,
                "log_to_driver": False,
                "configure_logging": False,
            }
            if address is None:
                kwargs["num_cpus"] = num_cpus
                ray.init(**kwargs)
            else:
                kwargs["address"] = address
                timeout = _connect_timeout()
                _probe(address, time.monotonic() + timeout)
                _ray_init(ray, kwargs, address, timeout)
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
