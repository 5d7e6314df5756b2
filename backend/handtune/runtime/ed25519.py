"""Ed25519 signature *verification* in plain Python (RFC 8032, sec. 5.1.7), public keys in
PEM, and a key's id: what a take-home unit needs to check an export without any package
beyond the standard library (the server signs with the ``cryptography`` package; the tests
hold this against it on random messages, keys and tampered signatures).

Verification only: no secret is handled here, so constant time does not matter. The check
is the RFC's cofactorless [S]B = R + [k]A, with S < L and both points canonically encoded.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import re

__all__ = ["KeyFileError", "key_id", "pem_of", "public_key_from_pem", "public_keys_from_pem", "verify"]

_P = 2**255 - 19
_L = 2**252 + 27742317777372353535851937790883648493  # the group's order
_D = -121665 * pow(121666, _P - 2, _P) % _P
_SQRT_M1 = pow(2, (_P - 1) // 4, _P)
# DER of an Ed25519 SubjectPublicKeyInfo up to the 32 key bytes (RFC 8410).
_SPKI_PREFIX = bytes.fromhex("302a300506032b6570032100")
_PEM = re.compile(rb"-----BEGIN PUBLIC KEY-----\s*([A-Za-z0-9+/=\s]+?)\s*-----END PUBLIC KEY-----")

Point = tuple[int, int, int, int]  # extended coordinates (X, Y, Z, T), x = X/Z, y = Y/Z


class KeyFileError(ValueError):
    """A public key file that is not an Ed25519 public key in PEM."""


def _add(p: Point, q: Point) -> Point:
    a = (p[1] - p[0]) * (q[1] - q[0]) % _P
    b = (p[1] + p[0]) * (q[1] + q[0]) % _P
    c = 2 * p[3] * q[3] * _D % _P
    d = 2 * p[2] * q[2] % _P
    e, f, g, h = b - a, d - c, d + c, b + a
    return e * f % _P, g * h % _P, f * g % _P, e * h % _P


def _mul(s: int, p: Point) -> Point:
    q: Point = (0, 1, 1, 0)
    while s > 0:
        if s & 1:
            q = _add(q, p)
        p = _add(p, p)
        s >>= 1
    return q


def _equal(p: Point, q: Point) -> bool:
    return (p[0] * q[2] - q[0] * p[2]) % _P == 0 and (p[1] * q[2] - q[1] * p[2]) % _P == 0


def _recover_x(y: int, sign: int) -> int | None:
    if y >= _P:
        return None  # not canonical
    x2 = (y * y - 1) * pow(_D * y * y + 1, _P - 2, _P) % _P
    if x2 == 0:
        return None if sign else 0
    x = pow(x2, (_P + 3) // 8, _P)
    if (x * x - x2) % _P:
        x = x * _SQRT_M1 % _P
    if (x * x - x2) % _P:
        return None
    if (x & 1) != sign:
        x = _P - x
    return x


def _decode(encoded: bytes) -> Point | None:
    y = int.from_bytes(encoded, "little")
    sign, y = y >> 255, y & ((1 << 255) - 1)
    x = _recover_x(y, sign)
    return None if x is None else (x, y, 1, x * y % _P)


_GY = 4 * pow(5, _P - 2, _P) % _P
_GX = _recover_x(_GY, 0)
assert _GX is not None
_BASE: Point = (_GX, _GY, 1, _GX * _GY % _P)


def verify(public_key: bytes, message: bytes, signature: bytes) -> bool:
    """Whether ``signature`` (64 bytes) is ``public_key``'s (32 bytes) Ed25519 signature of
    ``message``."""
    if len(public_key) != 32 or len(signature) != 64:
        return False
    a = _decode(public_key)
    r = _decode(signature[:32])
    s = int.from_bytes(signature[32:], "little")
    if a is None or r is None or s >= _L:
        return False
    k = int.from_bytes(hashlib.sha512(signature[:32] + public_key + message).digest(),
                       "little") % _L
    return _equal(_mul(s, _BASE), _add(r, _mul(k, a)))


def key_id(public_key: bytes) -> str:
    """A public key's id: the first 16 hex digits of SHA-256 over its 32 raw bytes (an
    export names the key that signed it by this id)."""
    return hashlib.sha256(public_key).hexdigest()[:16]


def public_keys_from_pem(text: bytes | str, where: str = "key") -> list[bytes]:
    """The raw 32-byte keys of every ``PUBLIC KEY`` block in ``text`` (a file may hold the
    keys of several rotations); a block that is not Ed25519 is an error naming ``where``."""
    data = text.encode() if isinstance(text, str) else text
    keys = []
    for number, match in enumerate(_PEM.finditer(data), 1):
        try:
            der = base64.b64decode(b"".join(match.group(1).split()), validate=True)
        except binascii.Error:
            raise KeyFileError(f"{where}: PUBLIC KEY block {number}: not base64") from None
        if len(der) != len(_SPKI_PREFIX) + 32 or not der.startswith(_SPKI_PREFIX):
            raise KeyFileError(f"{where}: PUBLIC KEY block {number}: not an Ed25519 public key")
        keys.append(der[len(_SPKI_PREFIX):])
    if not keys:
        raise KeyFileError(f"{where}: no '-----BEGIN PUBLIC KEY-----' block (expected the PEM "
                        "of `handtune keys export` or GET /api/keys)")
    return keys


def public_key_from_pem(text: bytes | str, where: str = "key") -> bytes:
    """The one key of a PEM file (see :func:`public_keys_from_pem`)."""
    keys = public_keys_from_pem(text, where)
    if len(keys) != 1:
        raise KeyFileError(f"{where}: {len(keys)} public keys, expected one")
    return keys[0]


def pem_of(public_key: bytes) -> str:
    """The PEM (SubjectPublicKeyInfo) of a raw 32-byte Ed25519 public key."""
    body = base64.b64encode(_SPKI_PREFIX + public_key).decode()
    return f"-----BEGIN PUBLIC KEY-----\n{body}\n-----END PUBLIC KEY-----\n"
