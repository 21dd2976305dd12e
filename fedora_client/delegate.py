"""The ClientApp's side of its SuperNode's client worker (:mod:`fedora_client.worker`): find it, start it
when there is none, hand it a fit. Imports no torch. Any failure to reach a worker returns None and the
ClientApp fits in its own process, as it would without one."""

from __future__ import annotations

import fcntl
import hashlib
import os
import secrets
import subprocess
import sys
import tempfile
import time
from logging import WARNING
from multiprocessing import AuthenticationError
from multiprocessing.connection import Client, Connection
from pathlib import Path

from flwr.common.logger import log

import fedora_client
from fedora_client.task import FitFailed, FitResult, FitTask

START_TIMEOUT_S = 60.0  # a new worker's imports take a few seconds; on a loaded host, more
CODE_DIR = Path(fedora_client.__file__).resolve().parent.parent  # the FedoraClient code this process runs


def runs_one_message_per_process() -> bool:
    """A deployed SuperNode starts a ``flwr-clientapp`` process for each message; a simulation worker, or a
    test calling the app, lives for many and gains nothing from a worker."""
    return Path(sys.argv[0]).name == "flwr-clientapp"


def fit_in_worker(task: FitTask, supernode_pid: int | None = None) -> tuple[FitResult, int] | None:
    """The fit's result and the worker's pid, or None when no worker could be reached. The worker lives as
    long as ``supernode_pid``: by default the SuperNode's process that started this one."""
    started = time.time()
    files = worker_files(os.getppid() if supernode_pid is None else supernode_pid)
    if files is None:
        return None
    socket, key_file = files["socket"], files["key"]
    try:
        with open(files["lock"], "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # one ClientApp at a time looks for, or starts, the worker
            reached = "client worker reached"
            connected = connect(socket, key_file)
            if connected is None:
                worker = start_worker(socket, key_file, files["pid"], files["log"])
                reached = "client worker started"
                connected = wait_for(socket, key_file, worker)
        if connected is None:
            return None
        connection, pid = connected
        waited = time.time() - started
        with connection:
            connection.send(task)
            reply = connection.recv()
    except (OSError, EOFError, AuthenticationError) as error:  # the worker died or left: fit here instead
        log(WARNING, "%s: client worker unreachable (%s); fitting in this process", task.name, error)
        return None
    if reply[0] == "error":
        raise FitFailed(f"{reply[1]}: {reply[2]}")
    result: FitResult = reply[1]
    return FitResult(result.wire, result.state, [(reached, waited)] + result.timings), pid


def worker_files(supernode_pid: int) -> dict | None:
    """The socket, key, lock and log of the worker of ``supernode_pid`` (and of this code: a new FAB brings
    new code, and a worker of its own)."""
    directory = private_directory()
    if directory is None:
        return None
    name = hashlib.sha256(f"{supernode_pid}:{CODE_DIR}".encode()).hexdigest()[:16]
    return {"pid": supernode_pid, **{kind: directory / f"{name}.{kind}" for kind in ("socket", "key", "lock", "log")}}


def private_directory() -> Path | None:
    """A directory of this user's, closed to others: the sockets and keys live there."""
    directory = Path(tempfile.gettempdir()) / f"fedora-client-workers-{os.getuid()}"
    try:
        directory.mkdir(mode=0o700, exist_ok=True)
        status = directory.lstat()
    except OSError:
        return None
    if status.st_uid != os.getuid() or status.st_mode & 0o077 or not directory.is_dir() or directory.is_symlink():
        log(WARNING, "%s is not a private directory of this user: no client worker", directory)
        return None
    return directory


def connect(socket: Path, key_file: Path) -> tuple[Connection, int] | None:
    """A connection to the worker and its pid (its first word), or None when there is none to reach."""
    if not socket.exists() or not key_file.is_file():
        return None
    try:
        connection = Client(str(socket), family="AF_UNIX", authkey=key_file.read_bytes())
    except (ConnectionRefusedError, FileNotFoundError):  # a worker that was killed left its socket
        socket.unlink(missing_ok=True)
        return None
    return connection, int(connection.recv())


def start_worker(socket: Path, key_file: Path, supernode_pid: int, log_file: Path) -> subprocess.Popen:
    if not key_file.is_file():
        descriptor = os.open(key_file, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(descriptor, "wb") as stream:
            stream.write(secrets.token_bytes(32))
    environment = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join(
            [str(CODE_DIR)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
        ),
    )
    socket.unlink(missing_ok=True)  # under the lock, with no worker answering: whatever is there is stale
    with open(log_file, "ab") as output:
        return subprocess.Popen(
            [
                sys.executable,
                "-m",
                "fedora_client.worker",
                "--socket",
                str(socket),
                "--key-file",
                str(key_file),
                "--watch-pid",
                str(supernode_pid),
            ],
            stdin=subprocess.DEVNULL,
            stdout=output,
            stderr=output,
            env=environment,
            start_new_session=True,
        )  # outlives this process; ends with the SuperNode's


def wait_for(socket: Path, key_file: Path, worker: subprocess.Popen) -> tuple[Connection, int] | None:
    """The new worker's connection once it listens; None if it exited first (its log says why) or took
    longer than ``START_TIMEOUT_S``."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline and worker.poll() is None:
        connected = connect(socket, key_file)
        if connected is not None:
            return connected
        time.sleep(0.05)
    return None
