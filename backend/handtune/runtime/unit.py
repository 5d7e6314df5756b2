"""The signed export ("unit") as bytes: canonical JSON, what is signed, and the checks that
refuse an unsigned, tampered or foreign file (docs/formats.md, "Signed export").

A unit file is exactly ``canonical({"content": ..., "signature": ...}) + "\\n"``: keys sorted,
no whitespace, floats as Python writes them (they round-trip exactly), ASCII only. The
signature is Ed25519 over ``SIGNATURE_DOMAIN + canonical(content)``. A reader checks the
signature *and* that the file is byte for byte the canonical form of what it parsed, so no
byte of the file can change unnoticed (not even one that parses to the same number, such as
``1e-05`` written ``1E-05``). Standard library only.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Sequence
from typing import Any

from .ed25519 import key_id, verify

FORMAT = "handtune-unit"
FORMAT_VERSION = 1
SIGNATURE_DOMAIN = b"handtune-unit/1\n"  # never valid as another kind of signed message
ALGORITHM = "ed25519"
MAX_BYTES = 512 * 1024**2

__all__ = ["ALGORITHM", "FORMAT", "FORMAT_VERSION", "MAX_BYTES", "SIGNATURE_DOMAIN", "UnitError",
           "canonical", "document_bytes", "read_unit", "signed_message", "summary"]


class UnitError(ValueError):
    """An export refused: the message names the file, what is wrong and where."""


def canonical(value: Any) -> bytes:
    """The one byte form of a JSON value that is signed and written."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False).encode("ascii")


def signed_message(content: Any) -> bytes:
    """What the signature covers: the domain, then the canonical content."""
    return SIGNATURE_DOMAIN + canonical(content)


def document_bytes(content: Any, signature: dict[str, Any]) -> bytes:
    """The file: the canonical document and one newline."""
    return canonical({"content": content, "signature": signature}) + b"\n"


def _first_difference(a: bytes, b: bytes) -> int:
    n = min(len(a), len(b))
    for i in range(0, n, 4096):  # blockwise: files run to megabytes
        if a[i:i + 4096] != b[i:i + 4096]:
            return i + next(j for j in range(min(4096, n - i)) if a[i + j] != b[i + j])
    return n


def read_unit(data: bytes, keys: bytes | Sequence[bytes], where: str = "unit") -> dict[str, Any]:
    """The content of a unit file after every check, or :class:`UnitError`.

    Args:
        data: the file's bytes.
        keys: the trusted raw Ed25519 public key(s); the one whose id the signature names is
            used (after a rotation a clinic keeps the old keys beside the new one).
        where: the file's name, for the messages.
    """
    trusted = [keys] if isinstance(keys, bytes) else list(keys)
    if len(data) > MAX_BYTES:
        raise UnitError(f"{where}: {len(data)} bytes, more than {MAX_BYTES}")
    try:
        document = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UnitError(f"{where}: not a handtune unit (not JSON: {exc})") from None
    except RecursionError:
        raise UnitError(f"{where}: not a handtune unit (JSON nested too deeply)") from None
    if not isinstance(document, dict) or not isinstance(document.get("content"), dict):
        raise UnitError(f"{where}: not a handtune unit (no 'content' object)")
    content, signature = document["content"], document.get("signature")
    if content.get("format") != FORMAT:
        raise UnitError(f"{where}: content.format: expected {FORMAT!r}, got "
                        f"{str(content.get('format'))[:40]!r}")
    if signature is None:
        raise UnitError(f"{where}: unsigned (no 'signature'): refused")
    if not isinstance(signature, dict) or set(signature) != {"algorithm", "key_id", "value"}:
        raise UnitError(f"{where}: signature: expected an object with algorithm, key_id, value")
    if set(document) != {"content", "signature"}:
        extra = sorted(set(document) - {"content", "signature"})
        raise UnitError(f"{where}: unexpected top-level keys {extra} (only content, signature)")
    if signature["algorithm"] != ALGORITHM:
        raise UnitError(f"{where}: signature.algorithm: expected {ALGORITHM!r}, got "
                        f"{str(signature['algorithm'])[:40]!r}")
    try:
        value = base64.b64decode(str(signature["value"]), validate=True)
    except ValueError:  # binascii.Error, or a string that is not ASCII
        value = b""
    # Canonical base64 only: spare bits in the last character would otherwise let a byte
    # of the file change without changing the signature.
    if len(value) != 64 or base64.b64encode(value).decode() != signature["value"]:
        raise UnitError(f"{where}: signature.value: expected 64 bytes in canonical base64")
    ids = {key_id(k): k for k in trusted}
    key = ids.get(signature["key_id"])
    if key is None:
        raise UnitError(
            f"{where}: signed by key {str(signature['key_id'])[:40]!r}, not by the given key"
            f"{'s' if len(ids) != 1 else ''} ({', '.join(ids) or 'none'}): refused")
    try:
        again = document_bytes(content, signature)
    except ValueError as exc:  # NaN or infinity cannot be in a canonical unit
        raise UnitError(f"{where}: not in canonical form ({exc}): refused") from None
    if again != data:
        raise UnitError(
            f"{where}: not in canonical form at byte {_first_difference(again, data)}: the file "
            "was changed after export: refused")
    if not verify(key, signed_message(content), value):
        raise UnitError(f"{where}: the signature does not match the content (key "
                        f"{signature['key_id']}): the file was changed after export: refused")
    if content.get("version") != FORMAT_VERSION:
        raise UnitError(f"{where}: content.version: {content.get('version')!r}, this runtime "
                        f"reads version {FORMAT_VERSION}")
    return content


def summary(content: dict[str, Any]) -> dict[str, Any]:
    """What ``handtune verify`` prints of a verified unit's content: decoder, version, who
    approved it, why and when, when it was exported and by whom, the audit chain head."""
    approval, audit = content.get("approval") or {}, content.get("audit") or {}
    head = audit.get("chain_head") or {}
    return {
        "decoder": (content.get("decoder") or {}).get("id"),
        "version": (content.get("parameters") or {}).get("version"),
        "approved_by": approval.get("by"), "reason": approval.get("reason"),
        "approved": approval.get("time"), "exported": (content.get("export") or {}).get("time"),
        "exported_by": (content.get("export") or {}).get("by"),
        "chain_head": {"seq": head.get("seq"), "mac": head.get("mac"),
                       "key_id": head.get("key_id")},
    }
