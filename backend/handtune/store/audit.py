"""The audit log's hash chain: each row carries the hash of the previous one, so an edited,
removed or reordered row shows (DESIGN.md, "Store")."""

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
SOURCES = ("page", "api", "optimiser")


def row_hash(prev_hash: str, row: Mapping[str, Any]) -> str:
    """sha256 (hex) over the previous hash and the row's canonical JSON."""
    fields = [row[name] for name in HASHED_FIELDS]
    text = json.dumps([prev_hash, fields], sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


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
