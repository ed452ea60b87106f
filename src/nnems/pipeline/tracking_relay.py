"""The tracking relay: one process that holds the MLflow client for the jobs of an invocation.

A job's start paid about 2 s for MLflow alone, importing it (about 1.3 s) and its SQLAlchemy
store (0.7-0.8 s), before any of its own work; for most of the pipeline's 130 jobs that was as
much as the work itself. The relay pays it once. Snakemake starts it when the workflow starts
(``onstart`` in the Snakefile, under ``tracking.relay: true``) and stops it when the workflow
ends; the jobs find it through the environment variable :data:`ENV_SOCKET` and send it
:mod:`nnems.pipeline.tracking`'s store operations (plain data: names, numbers, paths, frames)
over a Unix socket, one connection a request, and wait for each answer. The socket lives in a
directory only its user can enter (the messages are pickles).

What a job sees is the same as when it logs itself: each request is carried out before the
job goes on (its run is RUNNING while it runs, ends FINISHED, FAILED or KILLED with it), and a
store that fails gives :class:`~nnems.pipeline.tracking.TrackingUnavailable` with the same
message, which the job's ``on_unreachable`` policy handles. The relay carries out one request
at a time, so SQLite's single writer is never contended by the jobs (the file lock stays, for
writers outside the relay).

Where no relay answers (no variable, a job on another host than the relay, a relay that has
gone), the job opens its own client, as before; a relay that stops in the middle of a request
is an error of that request, not retried (it may have been carried out).

The relay imports MLflow and opens the stores it is told of (``--warm-store``, the invocation's
tracking URIs) as soon as it has answered the workflow's first ping, before any job's request:
MLflow's import and a store's first client were 2.8 s that the first jobs of every invocation
waited for (a single figure's only job, say). A request that arrives meanwhile waits for it as it
waited for the import before. A store that fails then is logged and left to the jobs' requests,
which report it as they always have; a SQLite store not created yet is left to them too.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import pickle
import socket
import struct
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from nnems.pipeline.tracking import TrackingUnavailable

logger = logging.getLogger(__name__)

ENV_SOCKET = "NNEMS_TRACKING_RELAY"
# The longest a job waits for one answer: a request queues behind the others' (logging a
# model takes about 0.3 s), never minutes, unless the store itself hangs.
ANSWER_TIMEOUT_S = 600.0
_HEADER = struct.Struct("!Q")
_FOLDER_PREFIX = "nnems-relay-"


class RelayFailed(TrackingUnavailable):
    """The relay took a request and did not answer it (it stopped, or timed out): the job's
    ``on_unreachable`` policy applies, as to a store that fails."""


# --- the wire: length-prefixed pickles over a Unix socket (the user's own, mode 0700) ---------


def _send(sock: socket.socket, message: Any) -> None:
    payload = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    sock.sendall(_HEADER.pack(len(payload)) + payload)


def _receive(sock: socket.socket) -> Any:
    header = _read_exactly(sock, _HEADER.size)
    return pickle.loads(_read_exactly(sock, _HEADER.unpack(header)[0]))


def _read_exactly(sock: socket.socket, size: int) -> bytes:
    chunks, remaining = [], size
    while remaining:
        chunk = sock.recv(min(remaining, 1 << 20))
        if not chunk:
            raise ConnectionError("the connection closed in the middle of a message")
        chunks.append(chunk)
        remaining -= len(chunk)
    return b"".join(chunks)


# --- the job's side -------------------------------------------------------------------------


def request(operation: str, kwargs: dict[str, Any]) -> tuple[bool, Any]:
    """Send one store operation to the relay; ``(False, None)`` when no relay answers.

    Returns ``(True, result)`` when the relay carried it out. Raises
    :class:`~nnems.pipeline.tracking.TrackingUnavailable` when the store failed (the relay's
    message), :class:`RelayFailed` (one) when the relay took the request and gave no answer,
    and ``RuntimeError`` naming the relay's exception for any other failure of the operation.
    """
    path = os.environ.get(ENV_SOCKET)
    if not path:
        return False, None
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        try:
            sock.settimeout(5.0)
            sock.connect(path)
        except OSError as error:
            # Nothing was sent: the job logs itself (a job on another host, a relay gone).
            logger.debug("No tracking relay at %s (%s); the job logs itself.", path, error)
            return False, None
        sock.settimeout(ANSWER_TIMEOUT_S)
        try:
            _send(sock, (operation, kwargs))
            status, payload = _receive(sock)
        except (OSError, ConnectionError) as error:
            raise RelayFailed(
                f"the tracking relay at {path} took {operation} and gave no answer ({error})"
            ) from None
    finally:
        sock.close()
    if status == "ok":
        return True, payload
    if status == "unavailable":
        raise TrackingUnavailable(payload)
    raise RuntimeError(f"the tracking relay's {operation} failed: {payload}")


# --- the relay's side -----------------------------------------------------------------------


def _answer(operation: str, kwargs: dict[str, Any]) -> tuple[str, Any]:
    from nnems.pipeline.tracking import STORE_OPERATIONS

    try:
        return "ok", STORE_OPERATIONS[operation](**kwargs)
    except TrackingUnavailable as error:
        return "unavailable", str(error)
    except Exception as error:  # noqa: BLE001 - the job reports it; the relay serves on
        logger.exception("%s failed", operation)
        return "error", f"{type(error).__name__}: {error}\n{traceback.format_exc()}"


def _warm_up(uris: Sequence[str]) -> None:
    """Import MLflow and open each existing store's client in this process (they are cached),
    so that the jobs' first requests find them ready.

    A store that fails is logged, not raised: the relay serves on, and the jobs' own requests
    name the problem. A SQLite store that does not exist yet is left alone: opening it would
    create it, holding the store's lock while the workflow's first job (the parent run, which
    creates it) waits.
    """
    from nnems.pipeline.tracking import check_reachable, sqlite_path

    started = time.perf_counter()
    try:
        import mlflow.tracking  # noqa: F401 - the import is the point
    except Exception as error:  # noqa: BLE001 - the first request names it to its job
        logger.warning("MLflow did not import at the relay's start: %s", error)
        return
    logger.info("Imported MLflow in %.2f s", time.perf_counter() - started)
    for uri in uris:
        database = sqlite_path(uri)
        if database is not None and not database.exists():
            logger.info("The store %s does not exist yet; the first request opens it", uri)
            continue
        started = time.perf_counter()
        try:
            check_reachable(uri)
        except Exception as error:  # noqa: BLE001 - the jobs' requests report it
            logger.warning("The store %s did not open at the relay's start: %s", uri, error)
        else:
            logger.info("Opened the store %s in %.2f s", uri, time.perf_counter() - started)


def serve(
    path: str | Path,
    *,
    parent_pid: int | None = None,
    idle_check_s: float = 1.0,
    warm_stores: Sequence[str] = (),
) -> None:
    """Answer requests at ``path`` until asked to stop or until ``parent_pid`` has gone.

    The socket is bound before MLflow is imported, so a job that starts at once finds the
    relay and queues behind the import rather than logging itself. ``warm_stores`` are opened
    (:func:`_warm_up`) once the first request has been answered: :func:`start`'s ping, by which
    the workflow knows the relay is up, so the workflow does not wait for them.
    """
    path = Path(path)
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(str(path))
    server.listen(64)
    server.settimeout(idle_check_s)
    logger.info("Tracking relay listening at %s (parent %s)", path, parent_pid)
    served = 0
    try:
        while True:
            try:
                connection, _ = server.accept()
            except TimeoutError:
                if parent_pid is not None and not _alive(parent_pid):
                    logger.info("The workflow (%s) has gone; the relay stops.", parent_pid)
                    return
                continue
            with connection:
                connection.settimeout(ANSWER_TIMEOUT_S)
                try:
                    operation, kwargs = _receive(connection)
                except (OSError, ConnectionError, pickle.UnpicklingError) as error:
                    logger.warning("A request could not be read: %s", error)
                    continue
                if operation == "stop":
                    _send(connection, ("ok", served))
                    return
                answer = ("ok", served) if operation == "ping" else _answer(operation, kwargs)
                served += operation != "ping"
                with contextlib.suppress(OSError):
                    _send(connection, answer)
            if warm_stores:
                _warm_up(warm_stores)
                warm_stores = ()
    finally:
        # Logged before the socket goes: stop() returns once it has gone, and the log is
        # then complete.
        logger.info("Tracking relay stops after %d requests", served)
        server.close()
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        if path.parent.name.startswith(_FOLDER_PREFIX):  # made by start(), for this relay
            with contextlib.suppress(OSError):
                path.parent.rmdir()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _control(path: str, operation: str, timeout_s: float) -> Any:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.settimeout(timeout_s)
        sock.connect(path)
        _send(sock, (operation, {}))
        return _receive(sock)[1]
    finally:
        sock.close()


def start(
    log_file: str | Path,
    *,
    parent_pid: int | None = None,
    timeout_s: float = 30.0,
    warm_stores: Sequence[str] = (),
) -> str:
    """Start a relay for this process's jobs; set :data:`ENV_SOCKET`; return the socket path.

    The socket lives in a new private directory under the system's temporary directory (a
    Unix socket's path is limited to about 100 characters). The relay stops when asked
    (:func:`stop`) or when ``parent_pid`` (default: this process) ends. It opens the stores
    ``warm_stores`` (tracking URIs) after answering this function's ping, while the jobs start.

    Raises
    ------
    RuntimeError
        The relay exited at its start, or did not answer within ``timeout_s``; its log says why.
    """
    folder = Path(tempfile.mkdtemp(prefix=_FOLDER_PREFIX))
    path = str(folder / "relay.sock")
    log_file = Path(log_file)
    log_file.parent.mkdir(parents=True, exist_ok=True)
    # Appended to: a later invocation (a single figure's target, say) keeps the log of the
    # run before it.
    with open(log_file, "a") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "nnems.pipeline.tracking_relay", "serve", "--socket", path,
             "--parent", str(parent_pid or os.getpid()),
             *(arg for uri in dict.fromkeys(warm_stores) for arg in ("--warm-store", uri))],
            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True,  # Ctrl-C in the terminal reaches the workflow, not the relay
        )  # fmt: skip
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            _control(path, "ping", timeout_s=5.0)
            break
        except OSError:
            if process.poll() is not None:
                with contextlib.suppress(OSError):
                    folder.rmdir()
                raise RuntimeError(
                    f"the tracking relay exited with status {process.returncode} at its start "
                    f"(see {log_file})"
                ) from None
            if time.monotonic() > deadline:
                process.kill()
                raise RuntimeError(
                    f"the tracking relay did not start within {timeout_s:.0f} s (see {log_file})"
                ) from None
            time.sleep(0.05)
    os.environ[ENV_SOCKET] = path
    return path


def stop() -> int | None:
    """Stop this process's relay (:data:`ENV_SOCKET`); the number of requests it answered."""
    path = os.environ.pop(ENV_SOCKET, None)
    if not path:
        return None
    try:
        served = _control(path, "stop", timeout_s=ANSWER_TIMEOUT_S)
    except OSError:
        served = None  # it had gone already
    # The relay removes its socket after its answer: wait for it, then for the directory.
    deadline = time.monotonic() + 10.0
    while Path(path).exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    with contextlib.suppress(FileNotFoundError):
        Path(path).unlink()
    with contextlib.suppress(OSError):
        Path(path).parent.rmdir()
    return served


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("serve", help="answer the jobs' store operations")
    run.add_argument("--socket", required=True)
    run.add_argument("--parent", type=int, help="stop when this process ends")
    run.add_argument(
        "--warm-store",
        action="append",
        default=[],
        help="a tracking URI to open at the start (repeatable)",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    serve(args.socket, parent_pid=args.parent, warm_stores=args.warm_store)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
