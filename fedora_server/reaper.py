"""``python -m fedora_server.reaper PARENT_PID MARKER``: stops a launch's processes if its ``fedora`` dies.

The launcher stops what it started on exit, Ctrl-C, SIGTERM and SIGHUP; nothing runs after a
SIGKILL, so each launch also starts this watchdog in its own session. When the parent is gone
(this process is re-parented), it ends every process whose environment holds ``MARKER``.
"""

from __future__ import annotations

import os
import sys
import time

from fedora_server.launch import stop_marked

POLL_S = 0.5


def main(argv: list[str]) -> int:
    parent, marker = int(argv[0]), argv[1]
    while os.getppid() == parent:
        time.sleep(POLL_S)
    stop_marked(marker.encode() + b"\0")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
