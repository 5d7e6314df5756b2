"""What a seal covers: the canonical JSON and SHA-256 digests of what the audit trail
vouches for (an audit row, a parameter version's whole document, a decoder's row and file)
and the HMAC-SHA256 that links one seal to the previous (:func:`seal_mac`). See
``docs/design.md``, "Audit trail".
"""

from __future__ import annotations

import hashlib
import hmac
import json
from collections.abc import Mapping
from typing import Any

__all__ = [
    "AUDIT_FIELDS", "GENESIS", "audit_digest", "canonical", "decoder_digest", "seal_mac",
    "sha256", "version_digest",
]

GENESIS = "0" * 64
# The audit row fields a seal covers (a column added later is not covered, never breaks it).
AUDIT_FIELDS = ("id", "time", "actor", "source", "decoder", "version", "path", "old", "new",
                "reason", "user", "note", "kind", "prev_hash", "hash")


def canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def sha256(value: Any) -> str:
    data = value if isinstance(value, bytes) else canonical(value).encode()
    return hashlib.sha256(data).hexdigest()


def _get(row: Mapping[str, Any], name: str) -> Any:
    try:
        return row[name]
    except (KeyError, IndexError):
        return None


def audit_digest(row: Mapping[str, Any]) -> str:
    return sha256([_get(row, name) for name in AUDIT_FIELDS])


def version_digest(row: Mapping[str, Any]) -> str:
    return sha256([row["decoder_id"], row["version"], row["created"], row["actor"],
                   row["source"], row["reason"], row["dofs"]])


def decoder_digest(row: Mapping[str, Any], file_bytes: bytes | None) -> str:
    return sha256([row["id"], row["session_id"], row["created"], row["file"], row["info"],
                   None if file_bytes is None else sha256(file_bytes)])


def seal_mac(key: bytes | None, prev: str, seq: int, time: str, kind: str, ref: str,
             digest: str, detail: str) -> str:
    """A seal's ``mac``: HMAC-SHA256 under ``key`` over the previous seal's mac and its own
    fields (``detail`` as stored, canonical JSON)."""
    message = canonical([prev, seq, time, kind, ref, digest, detail]).encode()
    return hmac.new(key or b"", message, hashlib.sha256).hexdigest()
