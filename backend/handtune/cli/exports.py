"""``handtune export``, ``handtune verify`` and ``handtune keys``: the signed export of a
parameter version, its verification anywhere, and the server's signing keys
(docs/formats.md, "Signed export")."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from .common import CommandError, add_data_dir, by_cli, data_dir


def _store(args: argparse.Namespace) -> Any:
    from ..store import Store

    where = data_dir(args)
    if not (where / "handtune.db").is_file():
        raise CommandError(f"{where}: no handtune store here (no handtune.db)")
    return Store(where, audit_key_file=getattr(args, "audit_key", None))


def _write(path: str, data: bytes) -> None:
    from ..files import write_atomic

    write_atomic(Path(path), lambda f: f.write(data))


def _cmd_export(args: argparse.Namespace) -> int:
    from ..unit_export import export_unit

    store = _store(args)
    try:
        who = by_cli()
        data = export_unit(store, args.decoder, args.version, actor=who["actor"],
                           user=who["user"], source=who["source"], reason=args.reason)
    finally:
        store.close()
    _write(args.output, data)
    print(f"wrote {args.output}: decoder {args.decoder} version {args.version}, "
          f"{len(data)} bytes, signed")
    return 0


def _cmd_verify(args: argparse.Namespace) -> int:
    from ..runtime import UnitError, load_keys, read_unit_file
    from ..runtime.unit import summary

    try:
        content = read_unit_file(args.unit, load_keys(args.key))
    except UnitError as exc:
        print(f"handtune: verify: REFUSED: {exc}")
        return 1
    info = summary(content)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    head = info["chain_head"]
    print(f"{args.unit}: signature verified\n"
          f"  decoder     {info['decoder']}\n"
          f"  version     {info['version']}\n"
          f"  approved by {info['approved_by']}\n"
          f"  reason      {info['reason'] or '—'}\n"
          f"  approved    {info['approved']}\n"
          f"  exported    {info['exported']} by {info['exported_by']}\n"
          f"  chain head  seal {head['seq']} {head['mac']} (audit key {head['key_id']})")
    return 0


def _cmd_keys_export(args: argparse.Namespace) -> int:
    ring = _ring(args)
    try:
        text = ring.pem(args.key_id, every=args.all)
    except LookupError as exc:
        raise CommandError(str(exc)) from None
    if args.output:
        _write(args.output, text.encode())
        print(f"wrote {args.output}")
    else:
        print(text, end="")
    return 0


def _cmd_keys_list(args: argparse.Namespace) -> int:
    for key in _ring(args).public_keys():
        print(f"{key['key_id']}  {key['created']}{'  current' if key['current'] else ''}")
    return 0


def _cmd_keys_rotate(args: argparse.Namespace) -> int:
    store = _store(args)  # the rotation is an audit event of that store
    try:
        from ..unit_export import key_ring, rotate_key

        old = key_ring(store).ensure()
        new = rotate_key(store, **by_cli())
    finally:
        store.close()
    print(f"signing key {new} is current; {old} and older keys stay listed, so their "
          "exports still verify")
    return 0


def _ring(args: argparse.Namespace) -> Any:
    from ..store.signing_keys import KeyRing, default_keys_dir

    where = data_dir(args)
    if not where.is_dir():
        raise CommandError(f"{where}: no such data directory")
    return KeyRing(default_keys_dir(where))


def add_exports_parser(commands: Any) -> None:
    """Register ``handtune export``, ``handtune verify`` and ``handtune keys``."""
    p = commands.add_parser("export", help="write a signed export of a parameter version "
                                           "(for a take-home unit: python -m handtune.runtime)")
    p.add_argument("decoder", metavar="DECODER_ID")
    p.add_argument("--version", type=int, required=True, metavar="N",
                   help="the parameter version to export")
    p.add_argument("-o", "--output", required=True, metavar="FILE")
    p.add_argument("--reason", default=None, help="why, for the audit log")
    add_data_dir(p, "the server's data directory")
    p.add_argument("--audit-key", default=None, metavar="FILE",
                   help="the audit key file (default: $HANDTUNE_AUDIT_KEY_FILE or DIR/audit.key)")
    p.set_defaults(func=_cmd_export)

    p = commands.add_parser("verify", help="verify a signed export against a public key "
                                           "(exit status 1 when refused)")
    p.add_argument("unit", metavar="UNIT_JSON")
    p.add_argument("--key", required=True, metavar="PEM",
                   help="the server's public key(s): `handtune keys export` or GET /api/keys")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_cmd_verify)

    p = commands.add_parser("keys", help="the server's signing keys for exports")
    keys = p.add_subparsers(dest="keys_command", required=True, metavar="ACTION")
    q = keys.add_parser("export", help="print (or write) the public key in PEM")
    q.add_argument("-o", "--output", default=None, metavar="FILE")
    q.add_argument("--all", action="store_true",
                   help="every key, old ones too (verifies exports made before a rotation)")
    q.add_argument("--key-id", default=None, metavar="ID", help="this key instead of the current")
    add_data_dir(q, "the server's data directory")
    q.set_defaults(func=_cmd_keys_export)
    q = keys.add_parser("list", help="the keys, oldest first")
    add_data_dir(q, "the server's data directory")
    q.set_defaults(func=_cmd_keys_list)
    q = keys.add_parser("rotate", help="make a new current key (old exports stay verifiable)")
    add_data_dir(q, "the server's data directory")
    q.add_argument("--audit-key", default=None, metavar="FILE")
    q.set_defaults(func=_cmd_keys_rotate)
