"""Verifying the seals: the report of what the keyed chain and the SHA-256 chain say.

:func:`check_seals` reads the ``seals``, ``audit``, ``param_versions`` and ``decoders``
tables and the recorded heads in one read transaction and checks that the seal chain links
and every MAC verifies, that every audit row, parameter version and decoder matches its latest
seal, that nothing sealed is gone without a ``deleted`` seal, that the audit table's SHA-256
chain holds and ends at its recorded head, and that the key is the one the chain was sealed
with. Each problem has a stable key (``audit:12:edited``, ``seal:17:mac``, ``key:missing``,
...); problems an admin acknowledged do not count. :meth:`~handtune.store.seals.Seals.check`
calls it. See ``docs/design.md``, "Audit trail".
"""

from __future__ import annotations

import hmac
import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from .audit_chain import verify_chain
from .db import Database, utc_now
from .seal_digests import GENESIS, audit_digest, decoder_digest, seal_mac, version_digest
from .seal_key import key_id

__all__ = ["check_seals"]


def check_seals(db: Database, key: bytes | None, key_file: Path,
                decoder_file: Callable[[Mapping[str, Any]], bytes | None]) -> dict[str, Any]:
    """Verify everything the seals of ``db`` vouch for under ``key`` (None: the key file
    ``key_file`` is missing); ``decoder_file`` reads a decoder row's file (None when it is
    gone). The report:

    ``{"ok", "state": "ok" | "locked", "checked", "seals", "audit_rows", "versions",
    "decoders", "head": {"seq", "time", "mac"}, "key": {"file", "id"}, "problems":
    [{"key", "what"}], "acknowledged", "first_bad", "sha256": {"ok", "rows",
    "first_bad"}}``; ``problems`` are the unacknowledged ones, ``first_bad`` the first
    audit row among them.
    """
    ident = None if key is None else key_id(key)  # the key's public name, as Seals.key_id
    with db.read() as c:
        seals = c.execute("SELECT * FROM seals ORDER BY seq").fetchall()
        rows = c.execute("SELECT * FROM audit ORDER BY id").fetchall()
        versions = c.execute("SELECT * FROM param_versions").fetchall()
        decoders = c.execute("SELECT * FROM decoders").fetchall()
        head = c.execute("SELECT value FROM meta WHERE key = 'seal_head'").fetchone()
        audit_head = c.execute("SELECT value FROM meta WHERE key = 'audit_head'").fetchone()
    problems: dict[str, str] = {}
    acknowledged: set[str] = set()
    latest: dict[tuple[str, str], str] = {}
    deleted_after: dict[str, int] = {}
    epoch: str | None = None
    prev = GENESIS
    for s in seals:
        if s["prev"] != prev:
            problems[f"seal:{s['seq']}:link"] = (
                f"seal {s['seq']} does not follow seal {s['seq'] - 1} (seals were removed, "
                "inserted or reordered)")
        detail = _json(s["detail"])
        if s["kind"] in ("key", "migration"):
            epoch = detail.get("key_id") if isinstance(detail, dict) else None
        mac = seal_mac(key, s["prev"], s["seq"], s["time"], s["kind"], s["ref"], s["digest"],
                        s["detail"])
        if (key is not None and epoch == ident
                and not hmac.compare_digest(mac, s["mac"])):
            problems[f"seal:{s['seq']}:mac"] = (
                f"seal {s['seq']} ({s['kind']} {s['ref']}) fails its HMAC: edited, or "
                "forged without the key")
        if s["kind"] == "acknowledge" and isinstance(detail, dict):
            acknowledged.update(detail.get("problems", []))
        latest[(s["kind"], s["ref"])] = s["digest"]
        if s["kind"] == "deleted":
            deleted_after[s["ref"]] = s["seq"]
        prev = s["mac"]
    if key is None:
        problems["key:missing"] = (
            f"the audit key file {key_file} is missing: the chain cannot be verified "
            "(restore the file, or acknowledge to continue under a new key)")
    elif seals and epoch != ident:
        problems[f"key:{ident}"] = (
            f"the audit key in {key_file} (id {ident}) is not the key the chain "
            f"was sealed with (id {epoch})")
    if head is not None and seals:
        recorded = _json(head[0])
        if (seals[-1]["seq"], seals[-1]["mac"]) != (recorded.get("seq"), recorded.get("mac")):
            problems[f"seal:{recorded.get('seq')}:head"] = (
                f"the last seal is {seals[-1]['seq']}, but seal {recorded.get('seq')} was "
                "recorded as the head (seals were removed)")
    elif head is not None and not seals:
        problems["seal:0:head"] = "every seal was removed"

    sealed = {"audit": set(), "version": set(), "decoder": set()}
    for (kind, ref) in latest:
        if kind in sealed:
            sealed[kind].add(ref)
    first_bad: list[int] = []
    for row in rows:
        ref = str(row["id"])
        digest = latest.get(("audit", ref))
        if digest is None:
            problems[f"audit:{ref}:unsealed"] = f"audit row {ref} has no seal (added "\
                "without the key)"
            first_bad.append(row["id"])
        elif digest != audit_digest(row):
            problems[f"audit:{ref}:edited"] = f"audit row {ref} differs from what was sealed"
            first_bad.append(row["id"])
        sealed["audit"].discard(ref)
    for ref in sorted(sealed["audit"], key=lambda r: int(r) if r.isdigit() else 0):
        problems[f"audit:{ref}:removed"] = f"audit row {ref} was sealed but is gone"
        if ref.isdigit():
            first_bad.append(int(ref))
    present_decoders = {d["id"] for d in decoders}
    for v in versions:
        ref = f"{v['decoder_id']}/{v['version']}"
        digest = latest.get(("version", ref))
        if digest is None:
            problems[f"version:{ref}:unsealed"] = f"parameter version {ref} has no seal"
        elif digest != version_digest(v):
            problems[f"version:{ref}:edited"] = (
                f"parameter version {ref} differs from what was sealed (its stored document "
                "was edited)")
        sealed["version"].discard(ref)
    for ref in sorted(sealed["version"]):
        decoder = ref.rsplit("/", 1)[0]
        if decoder not in present_decoders and decoder in deleted_after:
            continue
        problems[f"version:{ref}:removed"] = f"parameter version {ref} was sealed but is gone"
    for d in decoders:
        digest = latest.get(("decoder", d["id"]))
        if digest is None:
            problems[f"decoder:{d['id']}:unsealed"] = f"decoder {d['id']} has no seal"
        elif digest != decoder_digest(d, decoder_file(d)):
            problems[f"decoder:{d['id']}:edited"] = (
                f"decoder {d['id']} (its row or decoder_files/{d['file']}) differs from what "
                "was sealed")
        sealed["decoder"].discard(d["id"])
    for ref in sorted(sealed["decoder"]):
        if ref not in deleted_after:
            problems[f"decoder:{ref}:removed"] = f"decoder {ref} was sealed but is gone"

    ok_sha, count, bad = verify_chain(rows)
    if ok_sha and audit_head is not None:
        recorded = _json(audit_head[0])
        last = rows[-1] if rows else None
        if last is None or (last["id"], last["hash"]) != (recorded.get("id"),
                                                        recorded.get("hash")):
            ok_sha, bad = False, (last["id"] if last is not None else 0)
    if not ok_sha:
        problems[f"sha256:{bad}"] = f"the audit table's SHA-256 chain breaks at row {bad}"
        first_bad.append(bad)

    remaining = {k: v for k, v in problems.items() if k not in acknowledged}
    bad_rows = [int(k.split(":")[1]) for k in remaining
                if k.split(":")[0] in ("audit", "sha256") and k.split(":")[1].isdigit()]
    last_seal = seals[-1] if seals else None
    return {
        "ok": not remaining,
        "state": "ok" if not remaining else "locked",
        "checked": utc_now(),
        "seals": len(seals), "audit_rows": len(rows), "versions": len(versions),
        "decoders": len(decoders),
        "head": None if last_seal is None else {"seq": last_seal["seq"],
                                                 "time": last_seal["time"],
                                                 "mac": last_seal["mac"]},
        "key": {"file": str(key_file), "id": ident},
        "problems": [{"key": k, "what": v} for k, v in remaining.items()],
        "acknowledged": len(problems) - len(remaining),
        "first_bad": min(bad_rows) if bad_rows else None,
        "sha256": {"ok": ok_sha, "rows": count, "first_bad": bad},
    }


def _json(text: str) -> Any:
    try:
        return json.loads(text)
    except (TypeError, ValueError):
        return {}
