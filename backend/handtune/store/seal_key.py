"""The audit key: the file that holds the seals' HMAC key, outside the database.

``<data dir>/audit.key`` (mode 0600, made on first start) unless ``$HANDTUNE_AUDIT_KEY_FILE``
(or the server setting) puts it elsewhere: :func:`default_key_file`; :func:`read_key` reads it
(None when absent), :func:`make_key` makes one without ever replacing another process's, and
:func:`key_id` is a key's public name. See ``docs/design.md``, "Audit trail".
"""

from __future__ import annotations

import hashlib
import logging
import os
import secrets
from pathlib import Path

log = logging.getLogger("handtune.store.seals")  # its messages stay under the seals' name

__all__ = ["KEY_ENV", "KEY_FILE", "default_key_file", "key_id", "make_key", "read_key"]

KEY_FILE = "audit.key"
KEY_ENV = "HANDTUNE_AUDIT_KEY_FILE"


def default_key_file(data_dir: str | os.PathLike[str]) -> Path:
    """``$HANDTUNE_AUDIT_KEY_FILE``, else ``<data dir>/audit.key``."""
    override = os.environ.get(KEY_ENV)
    return Path(override) if override else Path(data_dir) / KEY_FILE


def key_id(key: bytes) -> str:
    """A short public name of a key (not the key): the first 16 hex of sha256("id" + key)."""
    return hashlib.sha256(b"handtune-audit-key-id:" + key).hexdigest()[:16]


def read_key(path: Path) -> bytes | None:
    """The key in ``path`` (hex), None when there is no such file; a malformed or short key is
    an error, a key others may read a warning."""
    try:
        text = path.read_text().strip()
    except FileNotFoundError:
        return None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise RuntimeError(f"{path}: not an audit key (64 hex digits)") from None
    if len(key) < 16:
        raise RuntimeError(f"{path}: an audit key of {len(key)} bytes is too short")
    if os.name == "posix" and path.stat().st_mode & 0o077:
        log.warning("%s: the audit key is readable by others (chmod 600 it)", path)
    return key


def make_key(path: Path) -> bytes:
    """A new 32-byte key in ``path`` (mode 0600); never replaces one another process made."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32) + "\n")
        f.flush()
        os.fsync(f.fileno())
    try:
        os.link(tmp, path)
    except FileExistsError:
        pass
    finally:
        tmp.unlink(missing_ok=True)
    key = read_key(path)
    assert key is not None
    return key
