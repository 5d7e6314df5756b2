"""The server's Ed25519 signing keys for signed exports, outside the database like
``audit.key`` (docs/security.md, "Signed exports").

``<data dir>/signing_keys/`` (mode 0700) unless ``$HANDTUNE_SIGNING_KEYS`` puts it
elsewhere: one ``<key id>.key`` per key (PKCS#8 PEM, mode 0600), its ``<key id>.pub``, and
``ring.json`` naming the current key and when each was made. Rotation makes a new current
key and keeps every old public key (and the old private key, never used again), so an export
signed before a rotation still verifies against the ring's public keys. A key's id is
:func:`handtune.runtime.ed25519.key_id` of its raw public key.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Any

from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from ..files import write_atomic
from ..runtime.ed25519 import key_id, pem_of
from .db import utc_now

KEYS_DIR = "signing_keys"
KEYS_ENV = "HANDTUNE_SIGNING_KEYS"
RING = "ring.json"

__all__ = ["KEYS_DIR", "KEYS_ENV", "KeyRing", "default_keys_dir"]


def default_keys_dir(data_dir: str | os.PathLike[str]) -> Path:
    """``$HANDTUNE_SIGNING_KEYS``, else ``<data dir>/signing_keys``."""
    override = os.environ.get(KEYS_ENV)
    return Path(override) if override else Path(data_dir) / KEYS_DIR


def _raw(private: Ed25519PrivateKey) -> bytes:
    return private.public_key().public_bytes(serialization.Encoding.Raw,
                                             serialization.PublicFormat.Raw)


class KeyRing:
    """The signing keys in ``directory``; the first use makes the first key."""

    def __init__(self, directory: str | os.PathLike[str]):
        self.directory = Path(directory)

    def _ring(self) -> dict[str, Any]:
        path = self.directory / RING
        try:
            ring = json.loads(path.read_text())
        except FileNotFoundError:
            return {"current": None, "keys": []}
        except (OSError, ValueError) as exc:
            raise RuntimeError(f"{path}: not a signing key ring ({exc})") from None
        if not isinstance(ring, dict) or not isinstance(ring.get("keys"), list):
            raise RuntimeError(f"{path}: not a signing key ring (no 'keys' list)")  # noqa: TRY004
        return ring

    def _write_ring(self, ring: dict[str, Any]) -> None:
        write_atomic(self.directory / RING, lambda f: f.write(
            (json.dumps(ring, indent=2) + "\n").encode()))

    def _new_key(self) -> str:
        """A new key's files (the private one 0600 from its first byte); its id."""
        self.directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        private = Ed25519PrivateKey.generate()
        ident = key_id(_raw(private))
        pem = private.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                    serialization.NoEncryption())
        tmp = self.directory / f".{ident}.{secrets.token_hex(4)}.tmp"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(pem)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.directory / f"{ident}.key")
        (self.directory / f"{ident}.pub").write_text(pem_of(_raw(private)))
        return ident

    def ensure(self) -> str:
        """The current key's id, making the first key when there is none."""
        ring = self._ring()
        if ring.get("current"):
            return str(ring["current"])
        return self.rotate()

    def rotate(self) -> str:
        """Make a new current key; the old ones stay (their exports stay verifiable)."""
        ring = self._ring()
        ident = self._new_key()
        ring["keys"].append({"id": ident, "created": utc_now()})
        ring["current"] = ident
        self._write_ring(ring)
        return ident

    def _private(self, ident: str) -> Ed25519PrivateKey:
        path = self.directory / f"{ident}.key"
        try:
            key = serialization.load_pem_private_key(path.read_bytes(), password=None)
        except FileNotFoundError:
            raise RuntimeError(f"{path}: the current signing key is missing") from None
        if not isinstance(key, Ed25519PrivateKey) or key_id(_raw(key)) != ident:
            raise RuntimeError(f"{path}: not the Ed25519 key {ident}")
        return key

    def sign(self, message: bytes) -> tuple[str, bytes]:
        """(key id, signature) of ``message`` under the current key."""
        ident = self.ensure()
        return ident, self._private(ident).sign(message)

    def public_keys(self) -> list[dict[str, Any]]:
        """Every key, oldest first: ``{"key_id", "created", "current", "pem"}``."""
        self.ensure()
        ring = self._ring()
        out = []
        for entry in ring["keys"]:
            ident = str(entry["id"])
            path = self.directory / f"{ident}.pub"
            try:
                pem = path.read_text()
            except FileNotFoundError:
                raise RuntimeError(f"{path}: a public signing key is missing") from None
            out.append({"key_id": ident, "created": entry.get("created"),
                        "current": ident == ring["current"], "pem": pem})
        return out

    def pem(self, ident: str | None = None, *, every: bool = False) -> str:
        """The PEM of the current key, of key ``ident``, or of every key (``every``)."""
        keys = self.public_keys()
        if every:
            return "".join(k["pem"] for k in keys)
        wanted = ident or next(k["key_id"] for k in keys if k["current"])
        for k in keys:
            if k["key_id"] == wanted:
                return k["pem"]
        raise LookupError(f"key id {wanted!r}: no such signing key in {self.directory} "
                          f"(keys: {', '.join(k['key_id'] for k in keys)})")
