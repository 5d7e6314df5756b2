"""Audit events of what reaches the hand without being a parameter change (docs/security.md,
"What is logged"): live start, stop, resume and the hand-matching task, in the name of the
signed-in account, with the reason given."""

from __future__ import annotations

from typing import Any

from ..store import Store
from .deps import Actor


def record_live(store: Store, actor: Actor, path: str, status: dict[str, Any] | None, *,
                reason: str | None, details: dict[str, Any] | None = None) -> None:
    """One ``live.*`` event (``path``: ``live.start``, ``live.stop``, ``live.resume``,
    ``live.task``) naming the decoder and parameter version the loop runs."""
    status = status or {}
    version = status.get("params_version")
    source = status.get("source")
    kind = source.get("kind") if isinstance(source, dict) else source
    new = {"state": status.get("state"), "source": kind, "params_version": version,
           **(details or {})}
    decoder = status.get("decoder")
    if not isinstance(decoder, str):
        store.users.record(path, by=actor.by(), reason=reason, new=new)
        return
    _record(store, actor, path, decoder, version if isinstance(version, int) else None, new,
            reason)


def _record(store: Store, actor: Actor, path: str, decoder: str, version: int | None,
            new: dict[str, Any], reason: str | None) -> None:
    from ..store.db import utc_now

    with store.db.write() as c:
        store.audit_log.event(c, utc_now(), path, decoder=decoder, version=version, new=new,
                              reason=reason, **actor.by())
