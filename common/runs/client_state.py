"""A client's learner state between the rounds of a run, kept so that a resumed server finds every client as
it was at the server's last checkpoint.

A client saves the state its round made before the server has aggregated and checkpointed that round; a
server stopped between the two resumes one round back and runs that round again. So each state is saved
under the round that made it, the newest one made before it is kept beside it, and a round starts from the
newest state made before that round: a round run again starts where its first try did. Imports no torch:
the ClientApp's process reads these files without it.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from common.files import write_with

UNRECORDED_ROUND = -1  # a file of a version that did not name its round: older than any that does
ROUND_FILE = re.compile(r"\.round-(\d+)\.pt")


@dataclass(frozen=True)
class SavedState:
    """The learner state that round ``made_in_round`` of a run left a client with."""

    made_in_round: int
    payload: bytes


def state_for_round(saved: Iterable[SavedState], server_round: int) -> SavedState | None:
    """The newest state made before ``server_round``; None when there is none (the client's first round)."""
    by_round = {state.made_in_round: state for state in saved}
    made = newest_before(by_round, server_round)
    return None if made is None else by_round[made]


def states_to_keep(saved: Iterable[SavedState], new: SavedState) -> list[SavedState]:
    """What a client keeps once round ``new.made_in_round`` is done: that round's state and the newest made
    before it (the one a rerun of that round starts from)."""
    before = state_for_round(saved, new.made_in_round)
    return [new] if before is None else [new, before]


class ClientStateFiles:
    """One client's saved states on disk, ``<directory>/<name>.round-<r>.pt``, written atomically."""

    def __init__(self, directory: Path, name: str) -> None:
        self.directory, self.name = directory, name

    def path(self, made_in_round: int) -> Path:
        return self.directory / f"{self.name}.round-{made_in_round}.pt"

    def saved_rounds(self) -> dict[int, Path]:
        """Round made in -> file; ``<name>.pt``, as older versions wrote it, counts as UNRECORDED_ROUND."""
        rounds = {}
        legacy = self.directory / f"{self.name}.pt"
        if legacy.is_file():
            rounds[UNRECORDED_ROUND] = legacy
        for path in self.directory.glob(f"{glob_escape(self.name)}.round-*.pt"):
            match = ROUND_FILE.fullmatch(path.name[len(self.name) :])
            if match is not None:
                rounds[int(match.group(1))] = path
        return rounds

    def load(self, server_round: int) -> tuple[Path, bytes] | None:
        """The file and contents of the newest state made before ``server_round``, or None."""
        rounds = self.saved_rounds()
        made = newest_before(rounds, server_round)
        if made is None:
            return None
        return rounds[made], rounds[made].read_bytes()

    def save(self, made_in_round: int, payload: bytes) -> None:
        """Write round ``made_in_round``'s state; keep the newest one made before it, remove the rest."""
        write_with(self.path(made_in_round), lambda stream: stream.write(payload))
        self.remove_all_but({made_in_round, newest_before(self.saved_rounds(), made_in_round)})

    def committed(self, server_round: int) -> None:
        """The server has checkpointed ``server_round``: no round up to it runs again, so only the newest state
        made by then is needed."""
        self.remove_all_but({newest_before(self.saved_rounds(), server_round + 1)})

    def remove_all_but(self, kept: set[int | None]) -> None:
        for made, path in self.saved_rounds().items():
            if made not in kept:
                path.unlink(missing_ok=True)


def newest_before(rounds: Iterable[int], server_round: int) -> int | None:
    """The latest of ``rounds`` before ``server_round``: the state that round starts from."""
    return max((made for made in rounds if made < server_round), default=None)


def glob_escape(text: str) -> str:
    return re.sub(r"([*?\[])", r"[\1]", text)
