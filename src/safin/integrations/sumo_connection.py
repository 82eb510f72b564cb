"""Finding and starting Eclipse SUMO for the co-simulation (``traci`` or ``libsumo``).

:func:`sumo_connection` starts a headless ``sumo`` (or ``sumo-gui``) with
``traci.start``, which picks a free port and retries the connection, or runs SUMO in
process with ``libsumo``; either way SUMO is closed when the block ends.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import itertools
import math
import os
import shutil
import subprocess
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "BACKENDS",
    "SumoError",
    "sumo_available",
    "sumo_binary",
    "sumo_connection",
    "sumo_version",
]

BACKENDS = ("traci", "libsumo")
"""How SUMO is run: a subprocess over TraCI, or in-process via libsumo."""


class SumoError(RuntimeError):
    """SUMO could not be started, or did something the co-simulation cannot use."""


# ------------------------------------------------------------------------ locating


def sumo_available() -> bool:
    """Whether the ``sumo`` binary (package ``eclipse-sumo``) and ``traci`` import."""
    try:
        sumo_binary()
        import traci  # noqa: F401
    except (ImportError, SumoError):
        return False
    return True


def _sumo_home() -> Path:
    try:
        sumo = importlib.import_module("sumo")
    except ImportError:
        env = os.environ.get("SUMO_HOME")
        if env:
            return Path(env)
        raise SumoError(
            "SUMO not found: pip install eclipse-sumo traci (or set SUMO_HOME)"
        ) from None
    return Path(sumo.SUMO_HOME)


def sumo_binary(name: str = "sumo") -> Path:
    """Path of a SUMO executable (``sumo``, ``netconvert``) of the installed SUMO.

    Raises:
        SumoError: SUMO is not installed.
    """
    path = _sumo_home() / "bin" / name
    if not path.is_file():
        found = shutil.which(name)
        if found is None:
            raise SumoError(f"{name}: not found in {path.parent} nor on PATH")
        return Path(found)
    return path


def _sumo_env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("SUMO_HOME", str(_sumo_home()))
    return env


def sumo_version() -> str:
    """The ``sumo --version`` banner's first line (e.g. ``Eclipse SUMO sumo 1.28.0``)."""
    out = subprocess.run(
        [str(sumo_binary()), "--version"],
        capture_output=True,
        text=True,
        check=True,
        env=_sumo_env(),
        timeout=30,
    )
    return out.stdout.splitlines()[0].strip()


# -------------------------------------------------------------------- connection


_LABELS = itertools.count()


@contextlib.contextmanager
def _stderr_to(sink: Any) -> Iterator[None]:
    """Point file descriptor 2 at ``sink`` while SUMO is launched (it inherits it).

    ``traci.start`` redirects only SUMO's stdout; its errors (bad options) and
    warnings go to stderr, which should land in the log as well.
    """
    if sink is subprocess.DEVNULL or not hasattr(sink, "fileno"):
        yield
        return
    saved = os.dup(2)
    try:
        os.dup2(sink.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _import_libsumo() -> Any:
    # libsumo 1.28 prints a pyarrow ABI warning on import; keep stdout clean.
    with contextlib.redirect_stdout(io.StringIO()):
        import libsumo
    return libsumo


@contextlib.contextmanager
def sumo_connection(
    args: Sequence[str],
    *,
    backend: str = "traci",
    timeout: float = 20.0,
    log: Path | None = None,
    binary: str = "sumo",
) -> Iterator[Any]:
    """Start a headless SUMO with ``args`` and yield its API; always close it.

    Args:
        args: SUMO options (without the binary and ``--remote-port``).
        backend: ``traci`` (subprocess, the yielded object is a
            ``traci.connection.Connection``) or ``libsumo`` (in-process, the module).
        timeout: Seconds to wait for a TraCI connection.
        log: File that receives SUMO's stdout and stderr (traci backend).
        binary: ``sumo`` or ``sumo-gui`` (traci backend).

    Yields:
        The API object: ``.vehicle``, ``.simulation``, ``.simulationStep()``,
        ``.load(args)``. For the traci backend its ``sumo_process`` attribute is the
        ``subprocess.Popen`` of SUMO.

    Raises:
        SumoError: SUMO did not start or did not accept the connection.
    """
    if backend not in BACKENDS:
        raise ValueError(
            f"backend: expected one of {', '.join(BACKENDS)}, got {backend!r}"
        )
    binary_path = str(sumo_binary(binary))
    if backend == "libsumo":
        lib = _import_libsumo()
        os.environ.setdefault("SUMO_HOME", str(_sumo_home()))
        try:
            lib.start([binary_path, *args])
        except Exception as e:
            raise SumoError(f"libsumo could not start SUMO: {e}") from e
        try:
            yield lib
        finally:
            with contextlib.suppress(Exception):
                lib.close()
        return

    import traci
    from traci.exceptions import FatalTraCIError, TraCIException

    label = f"safin-{os.getpid()}-{next(_LABELS)}"
    sink: Any = subprocess.DEVNULL
    with contextlib.ExitStack() as stack:
        if log is not None:
            sink = stack.enter_context(log.open("ab"))
        conn: Any = None
        proc: subprocess.Popen[bytes] | None = None
        try:
            # traci.start picks a free port, launches SUMO and retries the connection
            # (one retry a second); SUMO_HOME must point at the packaged SUMO.
            os.environ.setdefault("SUMO_HOME", str(_sumo_home()))
            try:
                with warnings.catch_warnings(), _stderr_to(sink):
                    warnings.simplefilter("ignore")  # traci warns on each port retry
                    traci.start(
                        [binary_path, *args],
                        numRetries=max(1, math.ceil(timeout)),
                        label=label,
                        stdout=sink,
                        doSwitch=False,
                    )
            except (FatalTraCIError, TraCIException, OSError) as e:
                detail = ""
                if log is not None and log.is_file():
                    tail = log.read_text(errors="replace").strip()
                    detail = f": {tail.splitlines()[-1]}" if tail else ""
                raise SumoError(
                    f"SUMO exited or did not connect ({e}){detail}"
                ) from None
            conn = traci.getConnection(label)
            proc = getattr(conn, "_process", None)
            conn.sumo_process = proc
            yield conn
        finally:
            if conn is not None:
                with contextlib.suppress(Exception):
                    conn.close(wait=False)
            if proc is not None:
                try:
                    proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=5.0)
