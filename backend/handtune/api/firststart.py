"""First start stays a two-command affair (docs/security.md, "Accounts"): with no admin yet the
server makes the account ``admin`` (no password: it signs in with the printed address and sets
one on the page), and the printed token, kept in ``data_dir/token``, is ``admin``'s API token.

Run by ``handtune serve`` before it prints the address, and by the app's lifespan (idempotent).
The first admin and its printed token are not audit events (nobody acted yet): their rows carry
their creation time, and the server log says so.
"""

from __future__ import annotations

import logging
import os
import secrets
from pathlib import Path

from ..store import UserRepository, secret_hash
from .auth import TOKEN_FILE

log = logging.getLogger(__name__)

FIRST_ADMIN = "admin"
PRINTED_TOKEN_NAME = "printed token (data directory)"


def _owner(users: UserRepository) -> str | None:
    accounts = users.all()
    names = {u["username"]: u for u in accounts}
    if FIRST_ADMIN in names and names[FIRST_ADMIN]["role"] == "admin":
        return FIRST_ADMIN
    admins = [u["username"] for u in accounts if u["role"] == "admin" and not u["disabled"]]
    return admins[0] if admins else None


def _replace_token_file(data_dir: Path) -> str:
    path = Path(data_dir) / TOKEN_FILE
    token = secrets.token_urlsafe(32)
    tmp = path.with_name(f".{TOKEN_FILE}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
    os.replace(tmp, path)
    return token


def ensure_admin(users: UserRepository, token: str, data_dir: Path | None = None) -> str:
    """Make the first ``admin`` when no admin exists, and make ``token`` an admin's API token
    when it is nobody's. Returns the token to print: ``token``, or, when it was revoked and
    came from ``data_dir/token``, a new one written there in its place."""
    if _owner(users) is None:
        if any(u["username"] == FIRST_ADMIN for u in users.all()):
            log.error("no enabled admin, and the name %r is taken by another role: make one "
                      "with `handtune users add NAME --role admin`", FIRST_ADMIN)
            return token
        users.add(FIRST_ADMIN, "admin", None, by=None)
        log.warning("first start: made the account %r (role admin, no password yet): sign in "
                    "with the printed address and set a password on the page", FIRST_ADMIN)
    owner = _owner(users)
    row = users.token_by_hash(secret_hash(token))
    if row is None and owner is not None:
        users.add_token(owner, PRINTED_TOKEN_NAME, secret_hash(token), by=None)
        log.info("the printed token is account %r's API token", owner)
    elif row is not None and row["revoked"] is not None:
        path = None if data_dir is None else Path(data_dir) / TOKEN_FILE
        if path is not None and path.is_file() and path.read_text().strip() == token \
                and owner is not None:
            token = _replace_token_file(Path(data_dir))  # type: ignore[arg-type]
            users.add_token(owner, PRINTED_TOKEN_NAME, secret_hash(token), by=None)
            log.warning("the printed token was revoked at %s: made a new one in %s",
                        row["revoked"], path)
        else:
            log.error("the configured token was revoked at %s: it opens nothing",
                      row["revoked"])
    return token
