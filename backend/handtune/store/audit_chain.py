"""The audit table's SHA-256 chain, as pure functions of its rows (docs/design.md, "Audit
trail"): each row's hash covers the previous row's hash and the row's canonical JSON, so an
edited, removed or reordered row shows. Imports nothing of the store: the log that writes the
chain (:mod:`.audit`) and the seals that check it (:mod:`.seals`, :mod:`.seal_check`) both
read it from here."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from typing import Any

GENESIS = "0" * 64
# The fields a row's hash covers, in this order; ``prev_hash`` and ``hash`` are not part of it.
HASHED_FIELDS = (
    "id", "time", "actor", "source", "decoder", "version", "path", "old", "new", "reason",
)
# Fields a row's hash covers after those when any of them is set (every row written since
# accounts exist): old rows, which lack them, hash exactly as before.
EXTENDED_FIELDS = ("user", "note", "kind")


def row_hash(prev_hash: str, row: Mapping[str, Any]) -> str:
    """sha256 (hex) over the previous hash and the row's canonical JSON."""
    fields = [row[name] for name in HASHED_FIELDS]
    extended = [_field(row, name) for name in EXTENDED_FIELDS]
    if extended[0] is not None or extended[1] is not None or extended[2] not in (None, "param"):
        fields += extended
    text = json.dumps([prev_hash, fields], sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def _field(row: Mapping[str, Any], name: str) -> Any:
    """``row[name]``, None when the row (a dict or an ``sqlite3.Row``) lacks it."""
    try:
        return row[name]
    except (KeyError, IndexError):
        return None


def verify_chain(rows: Iterable[Mapping[str, Any]]) -> tuple[bool, int, int | None]:
    """Check rows in id order: each ``prev_hash`` is the previous row's ``hash`` (the first's is
    :data:`GENESIS`) and each ``hash`` matches its content.

    Returns:
        (ok, rows checked, id of the first bad row or None).
    """
    prev = GENESIS
    count = 0
    for row in rows:
        count += 1
        if row["prev_hash"] != prev or row_hash(prev, row) != row["hash"]:
            return False, count, int(row["id"])
        prev = row["hash"]
    return True, count, None
