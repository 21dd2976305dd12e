"""What `fedora run` shows: one live progress display over the rounds, a line per evaluated round, the summary.

Everything Flower and Ray print goes to ``<run>/logs/flower.log``; the console keeps the server's
evaluated-round lines, its final line, and warnings and errors (``--verbose`` shows everything). On a
terminal a tqdm bar shows round k of N, elapsed time, ETA, the latest score and the weight entropy;
elsewhere (a pipe, CI, a test) only the permanent lines are printed.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import IO

from tqdm import tqdm

ANSI = re.compile(r"\x1b\[[0-9;]*m")
LEVEL = re.compile(r"^(INFO|WARNING|ERROR|DEBUG)\s*:\s*")
ROUND_LINE = re.compile(r"^round\s+(\d+)/(\d+) \|")
POSTFIX = re.compile(r"(score|H\(w\))\s+(-?[\d.]+)")
KEPT = ("final:", "run failed:", "resuming ")  # the server's own lines worth keeping on the console
# Flower's notices about its own API and defaults (the federation size is set explicitly), kept in the log file
NOISE = ("DEPRECATED", "default simulated SuperNodes changed")


class RunConsole:
    """Receives every line a run produces and keeps the ones a reader needs."""

    def __init__(
        self,
        rounds: int,
        log_file: Path | None = None,
        verbose: bool = False,
        stream: IO[str] | None = None,
        prefix: str = "",
    ) -> None:
        self.stream = stream or sys.stdout
        self.verbose = verbose
        self.prefix = prefix  # which run of an experiment's grid the lines are about
        if log_file is not None:
            log_file.parent.mkdir(parents=True, exist_ok=True)
        self.log = log_file.open("a") if log_file is not None else None
        self.bar = tqdm(
            total=rounds,
            unit="round",
            desc="rounds",
            file=self.stream,
            dynamic_ncols=True,
            leave=False,
            disable=verbose or not self.stream.isatty(),
        )

    def line(self, raw: str) -> None:
        """One line of Flower's stream, or one of the server's own progress lines."""
        if self.log is not None:
            self.log.write(raw + "\n")
            self.log.flush()
        if self.verbose:
            self.write(raw)
            return
        clean = ANSI.sub("", raw).strip()
        level = LEVEL.match(clean)
        text = clean[level.end() :].strip() if level else clean
        round_line = ROUND_LINE.match(text)
        if round_line:
            self.bar.n = int(round_line.group(1))
            self.bar.set_postfix(dict(POSTFIX.findall(text)), refresh=True)
            if "return" in text:  # an evaluated round
                self.write(text)
        elif text.startswith(KEPT):
            self.write(text)
        elif level and level.group(1) in ("WARNING", "ERROR") and not any(noise in text for noise in NOISE):
            self.write(f"{level.group(1).lower()}: {text}")

    def write(self, text: str) -> None:
        text = "\n".join(self.prefix + line for line in text.splitlines())
        if self.bar.disable:
            print(text, file=self.stream, flush=True)
        else:
            self.bar.write(text, file=self.stream)

    def close(self) -> None:
        self.bar.close()
        if self.log is not None:
            self.log.close()


def dataset_progress(stream: IO[str] | None = None) -> Callable[[str], None]:
    """First-use dataset builds: one line updated in place on a terminal, only each build's last line elsewhere."""
    stream = stream or sys.stdout
    step = re.compile(r"(\d+)/(\d+)")

    def show(text: str) -> None:
        match = step.search(text)
        done = match is None or match.group(1) == match.group(2)
        if stream.isatty():
            print(f"\r{text}\x1b[K", end="\n" if done else "", file=stream, flush=True)
        elif done:
            print(text, file=stream, flush=True)

    return show
