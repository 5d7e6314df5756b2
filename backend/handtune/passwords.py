"""Passwords: Argon2id hashes (argon2-cffi) and the rules a new password must meet
(docs/security.md, "Accounts").

Hashing costs ~90 ms of one core and 46 MiB on purpose: call it off the event loop
(argon2-cffi releases the interpreter lock while it works) and outside any database
transaction.
"""

from __future__ import annotations

import functools
import secrets

from argon2 import PasswordHasher, Type
from argon2.exceptions import InvalidHashError, VerificationError

from .errors import Refused

# OWASP's first Argon2id configuration (Password Storage Cheat Sheet): m = 46 MiB, t = 1
# pass, p = 1 lane, 16-byte salt, 32-byte tag. One lane keeps a sign-in on one core of the
# clinic's 2-core server (the other stays with the live loop); RFC 9106's low-memory profile
# (64 MiB, t = 3, p = 4) took 460 ms of both cores there. Each hash records its parameters
# (PHC string), so a later change still verifies old hashes.
HASHER = PasswordHasher(time_cost=1, memory_cost=46 * 1024, parallelism=1, hash_len=32,
                        salt_len=16, type=Type.ID)
MIN_LENGTH = 10
MAX_LENGTH = 1024  # longer inputs only cost the server time


def check_new_password(password: object, username: str) -> str:
    """``password`` when it may be set for ``username``; else :class:`Refused` (422) saying
    which rule it breaks."""
    if not isinstance(password, str):
        raise Refused(422, "password: expected a string")
    if len(password) < MIN_LENGTH:
        raise Refused(422, f"password: at least {MIN_LENGTH} characters (got {len(password)})")
    if len(password) > MAX_LENGTH:
        raise Refused(422, f"password: at most {MAX_LENGTH} characters")
    if password.strip().lower() == username.lower():
        raise Refused(422, "password: must not be the username")
    if len(set(password)) < 3:
        raise Refused(422, "password: use at least 3 different characters")
    return password


def hash_password(password: str) -> str:
    """The Argon2id hash (PHC string) of ``password``, with a fresh random salt."""
    return HASHER.hash(password)


@functools.cache
def _decoy() -> str:
    return HASHER.hash(secrets.token_urlsafe(16))


def verify_password(stored: str | None, password: str) -> bool:
    """Whether ``password`` matches the ``stored`` hash. With no hash (an unknown account, or
    one without a password) a decoy hash is checked, so that the answer takes as long."""
    try:
        if stored is None:
            HASHER.verify(_decoy(), password)
            return False
        return HASHER.verify(stored, password)
    except (VerificationError, InvalidHashError):
        return False


def needs_rehash(stored: str) -> bool:
    """Whether ``stored`` was made with other parameters than :data:`HASHER`'s."""
    try:
        return HASHER.check_needs_rehash(stored)
    except InvalidHashError:
        return True
