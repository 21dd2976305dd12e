"""A SuperNode's client worker: one long-lived process that runs the fits of its ClientApp processes.

A deployed SuperNode starts a fresh ``flwr-clientapp`` process for every message (Flower's design), and
importing torch and the learner is most of what such a process pays before its first step (about 2 CPU-s).
The ClientApp therefore hands its fit (:class:`FitTask`) to this worker, which imported them once, over a
Unix socket in a directory only its user can enter, authenticated by a key file. The worker keeps nothing
between fits but its imports: the learner state still travels in the message's ``Context`` and the
``state-dir``, so a worker that dies loses nothing. It exits when its SuperNode's process is gone or after
``IDLE_S`` without a fit. Started by the ClientApp (:mod:`fedora_client.delegate`), not by hand.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import threading
import time
import traceback
from multiprocessing.connection import Listener
from pathlib import Path

from fedora_client.fit import run_fit

IDLE_S = 600.0  # longer than any round's wait between two fits of a client in practice


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m fedora_client.worker", description=__doc__)
    parser.add_argument("--socket", required=True, type=Path)
    parser.add_argument("--key-file", required=True, type=Path)
    parser.add_argument("--watch-pid", required=True, type=int, help="exit when this process is gone")
    parser.add_argument("--idle-s", type=float, default=IDLE_S)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s fedora client worker %(process)d: %(message)s")
    listener = Listener(str(args.socket), family="AF_UNIX", authkey=args.key_file.read_bytes())
    signal.signal(signal.SIGTERM, lambda *_: leave(args.socket, args.key_file, "terminated"))
    activity = {"busy": False, "last": time.monotonic()}
    threading.Thread(
        target=watch, args=(args.socket, args.key_file, args.watch_pid, args.idle_s, activity), daemon=True
    ).start()
    logging.info("serving %s for process %d", args.socket, args.watch_pid)
    while True:
        try:
            connection = listener.accept()
        except Exception as error:  # a peer without the key, or one that hung up: serve the next
            logging.warning("refused a connection: %s", error)
            continue
        with connection:
            activity["busy"] = True
            try:
                connection.send(os.getpid())
                task = connection.recv()
                try:
                    reply: tuple = ("ok", run_fit(task))
                except Exception as error:
                    logging.error("%s's fit raised:\n%s", getattr(task, "name", "?"), traceback.format_exc())
                    reply = ("error", type(error).__name__, str(error))
                connection.send(reply)
            except (EOFError, OSError) as error:  # the ClientApp process went away mid-fit
                logging.warning("lost a ClientApp connection: %s", error)
            finally:
                activity.update(busy=False, last=time.monotonic())


def watch(socket: Path, key_file: Path, pid: int, idle_s: float, activity: dict) -> None:
    """Ends the worker once its SuperNode's process is gone, or it has been idle for ``idle_s``."""
    while True:
        time.sleep(1.0)
        idle = not activity["busy"] and time.monotonic() - activity["last"] > idle_s
        if idle or not alive(pid):
            leave(socket, key_file, f"idle for {idle_s:.0f} s" if idle else f"process {pid} is gone")


def leave(socket: Path, key_file: Path, why: str) -> None:
    """Exit now, taking the socket and key along (the log and the lock file stay)."""
    logging.info("exiting: %s", why)
    socket.unlink(missing_ok=True)
    key_file.unlink(missing_ok=True)
    os._exit(0)


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, another user's
        return True
    return True


if __name__ == "__main__":
    main()
