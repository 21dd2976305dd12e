"""Which client name each Flower node is recorded under: names are claimed by clients, so they are not trusted.

Flower's node ids are random per run; a client's name (``client-name``) is what metrics.csv, the checkpoint and
the sampling order key on. A name is bounded where it enters (:func:`is_usable_name`); a node that claims
an unusable name, or one another connected node holds, is recorded as ``node-<id>``, so two nodes never share
one metrics column and no name can split a log line or a CSV header.
"""

from __future__ import annotations

from collections.abc import Collection
from logging import WARNING

from flwr.common.logger import log

from common.algorithm.report import CLIENT_NAME_RULE, is_usable_name, shown


class ClientNames:
    def __init__(self) -> None:
        self.names: dict[str, str] = {}  # node id -> the client name recorded for it
        self.owners: dict[str, str] = {}  # client name -> the node id that holds it

    def __contains__(self, cid: str) -> bool:
        return cid in self.names

    def name_of(self, cid: str) -> str:
        """The name recorded for node ``cid``, or ``node-<id>`` while it has none."""
        return self.names.get(cid, f"node-{cid}")

    def sort_key(self, cid: str) -> str:
        """Orders nodes by recorded name; unnamed nodes sort last, by id."""
        return self.names.get(cid, f"~{cid}")

    def record(self, cid: str, claimed: str, connected: Collection[str]) -> str:
        """The name recorded for node ``cid``: the one it claims, unless that is unusable or another node of
        ``connected`` holds it (then ``node-<id>``). A restarted SuperNode comes back with a new node id; its
        name passes to it once the old node is gone."""
        if cid in self.names:
            return self.names[cid]
        if claimed and not is_usable_name(claimed):
            log(
                WARNING,
                "node %s claims the client name %s (expected %s): recorded as node-%s",
                cid,
                shown(claimed),
                CLIENT_NAME_RULE,
                cid,
            )
            claimed = ""
        if claimed and self.owners.get(claimed) not in (None, cid) and self.owners[claimed] not in connected:
            self.names.pop(self.owners.pop(claimed), None)
        owner = self.owners.setdefault(claimed, cid) if claimed else None
        if owner == cid:
            self.names[cid] = claimed
        else:
            self.names[cid] = f"node-{cid}"
            if claimed:
                log(
                    WARNING,
                    "node %s claims the client name %s of node %s: recorded as %s",
                    cid,
                    claimed,
                    owner,
                    self.names[cid],
                )
        return self.names[cid]
