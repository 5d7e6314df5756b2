"""Signed exports: a parameter version of a stored decoder as one self-contained unit that
proves its parameters (docs/formats.md, "Signed export"), for the API, the CLI and the report.

The unit carries what the live loop runs (channels and their order, baseline, the filter's
matrices and the gain sequence and transitions it steps with, rate, the parameter version's
per-DOF values, modes and stages, the top speed, the safety rules and their input ranges),
the version's and the decoder's seals (checked against what is stored before anything is
signed), the audit chain head at export, who approved the version and why, and who exported
it when; signed with the server's current Ed25519 key (:mod:`.store.signing_keys`). Each
export is an audit event (``decoder.export``) in the same transaction as the head it names.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
from typing import Any

from .decoder import Decoder
from .errors import Refused
from .live.control import DEFAULT_TOP_SPEED
from .live.safety import SafetyConfig
from .runtime.unit import ALGORITHM, FORMAT, FORMAT_VERSION, document_bytes, signed_message
from .store.db import utc_now
from .store.errors import NotFound
from .store.seal_digests import decoder_digest, version_digest
from .store.signing_keys import KeyRing, default_keys_dir

EXPORT_EVENT = "decoder.export"

__all__ = ["EXPORT_EVENT", "export_unit", "key_ring", "list_exports", "rotate_key"]


def key_ring(store: Any) -> KeyRing:
    """The signing keys of ``store``'s data directory (or ``$HANDTUNE_SIGNING_KEYS``)."""
    return KeyRing(default_keys_dir(store.data_dir))


def _decoder_content(decoder_id: str, info: dict[str, Any], model: Decoder,
                     file_bytes: bytes) -> dict[str, Any]:
    kf = model.kf_
    return {
        "id": decoder_id, "session": info.get("session"), "created": info.get("created"),
        "file_sha256": hashlib.sha256(file_bytes).hexdigest(),
        "rate_hz": float(model.rate_hz_), "lag_samples": int(model.lag_),
        "dof_names": list(model.dof_names_), "channel_kinds": list(model.channel_kinds_),
        "channels": [int(c) for c in model.channels_], "baseline": model.baseline_.tolist(),
        "kalman": {"A": kf.A_.tolist(), "W": kf.W_.tolist(), "H": kf.H_.tolist(),
                   "Q": kf.Q_.tolist()},
        # What the loop steps with, exactly: K_t and (I - K_t H) A until convergence.
        "gains": kf.gains_.tolist(), "transitions": kf.transitions_.tolist(),
        # The movement gate's classifier, when the decoder has one (the gate stage reads it).
        **({} if getattr(model, "gate_", None) is None else {"gate": model.gate_.to_dict()}),
    }


def _seal(c: Any, kind: str, ref: str) -> dict[str, Any] | None:
    row = c.execute("SELECT seq, time, digest, mac FROM seals WHERE kind = ? AND ref = ? "
                    "ORDER BY seq DESC LIMIT 1", (kind, ref)).fetchone()
    return None if row is None else dict(row)


def export_unit(store: Any, decoder_id: str, version: int, *, actor: str, source: str,
                user: str | None = None, note: str | None = None,
                reason: str | None = None) -> bytes:
    """The signed unit file (bytes) of ``decoder_id`` at parameter ``version``; recorded as
    an audit event. Refused (409) when the decoder or the version differs from its seal."""
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise Refused(422, f"version: expected a parameter version >= 1, got {version!r}")
    info = store.get_decoder(decoder_id)  # NotFound: 404
    params = store.params(decoder_id, version)  # NotFound: 404
    file_bytes = store.decoder_path(decoder_id).read_bytes()
    model = Decoder.from_json(file_bytes.decode())
    decoder = _decoder_content(decoder_id, info, model, file_bytes)
    rules = dataclasses.asdict(SafetyConfig())  # the live service's rules
    rules["input_range"] = None if model.input_range_ is None else model.input_range_.tolist()
    ring = key_ring(store)
    ring.ensure()  # the key exists before the transaction
    with store.db.write() as c:
        row = c.execute("SELECT * FROM param_versions WHERE decoder_id = ? AND version = ?",
                        (decoder_id, version)).fetchone()
        drow = c.execute("SELECT * FROM decoders WHERE id = ?", (decoder_id,)).fetchone()
        if row is None or drow is None:
            raise NotFound("params version", f"{decoder_id} v{version}")
        version_seal = _seal(c, "version", f"{decoder_id}/{version}")
        decoder_seal = _seal(c, "decoder", decoder_id)
        if version_seal is None or version_seal["digest"] != version_digest(row):
            raise Refused(409, f"decoder {decoder_id} version {version}: the stored version "
                               "does not match its seal (GET /api/audit/verify): not exported")
        if decoder_seal is None or decoder_seal["digest"] != decoder_digest(drow, file_bytes):
            raise Refused(409, f"decoder {decoder_id}: the stored decoder does not match its "
                               "seal (GET /api/audit/verify): not exported")
        head = c.execute("SELECT seq, time, kind, mac FROM seals ORDER BY seq DESC LIMIT 1"
                         ).fetchone()
        now = utc_now()
        content = {
            "format": FORMAT, "version": FORMAT_VERSION, "decoder": decoder,
            "parameters": {**params.to_dict(), "top_speed": DEFAULT_TOP_SPEED},
            "safety": rules,
            "approval": {"by": row["actor"], "source": row["source"], "reason": row["reason"],
                         "time": row["created"]},
            "audit": {"version_seal": version_seal, "decoder_seal": decoder_seal,
                      "chain_head": {**dict(head), "key_id": store.seals.key_id}},
            "export": {"time": now, "by": actor, "user": user, "source": source, "note": note,
                       "reason": reason},
        }
        ident, signature = ring.sign(signed_message(content))
        data = document_bytes(content, {"algorithm": ALGORITHM, "key_id": ident,
                                        "value": base64.b64encode(signature).decode()})
        store.audit_log.event(
            c, now, EXPORT_EVENT, actor=actor, user=user, source=source, reason=reason,
            decoder=decoder_id, version=version, note=note,
            new={"key_id": ident, "sha256": hashlib.sha256(data).hexdigest(),
                 "bytes": len(data), "chain_head": head["seq"]})
    return data


def list_exports(store: Any, decoder_id: str) -> list[dict[str, Any]]:
    """The exports of a decoder, oldest first: which version went home, when, by whom,
    signed with which key, and the SHA-256 of the file."""
    store.get_decoder(decoder_id)  # NotFound: 404
    rows = store.audit(decoder=decoder_id, kind="event")
    return [{"time": r["time"], "version": r["version"], "by": r["user"] or r["actor"],
             "source": r["source"], "reason": r["reason"], "note": r["note"],
             "key_id": (r["new"] or {}).get("key_id"), "sha256": (r["new"] or {}).get("sha256"),
             "bytes": (r["new"] or {}).get("bytes"), "audit_id": r["id"]}
            for r in rows if r["path"] == EXPORT_EVENT]


def rotate_key(store: Any, *, actor: str, source: str, user: str | None = None,
               note: str | None = None) -> str:
    """A new current signing key (the old ones stay listed); an audit event
    (``keys.rotate``) names both ids."""
    ring = key_ring(store)
    old = ring.ensure()
    new = ring.rotate()
    with store.db.write() as c:
        store.audit_log.event(c, utc_now(), "keys.rotate", actor=actor, user=user,
                              source=source, old=old, new=new, note=note)
    return new
