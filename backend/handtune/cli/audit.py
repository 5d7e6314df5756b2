"""``handtune audit verify`` and ``handtune audit head``: the audit trail of a data directory,
read beside a running server (docs/security.md); ``handtune audit new-store`` and
``handtune audit new-key``: an admin's answer to a store whose database or key is gone
(handtune.store.datadir), with the server stopped."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from .common import CommandError, add_data_dir, by_cli, data_dir


def _audit_store(args: argparse.Namespace):
    """The audit trail of ``--data-dir`` (with ``--audit-key``), without the rest of a store:
    nothing is swept or marked, a running server is not disturbed."""
    from ..store.audit import AuditLog
    from ..store.datadir import open_database
    from ..store.seals import Seals

    # Nothing is made: no store, or a key without its database, is refused (exit status 2);
    # a missing key is what the verification reports.
    db = open_database(data_dir(args), args.audit_key, create=False, need_key=False)
    try:
        return db, AuditLog(db, Seals(db, args.audit_key))
    except RuntimeError as exc:  # an unreadable key file
        db.close()
        raise CommandError(str(exc)) from None
    except BaseException:
        db.close()
        raise


def _cmd_audit_verify(args: argparse.Namespace) -> int:
    db, audit = _audit_store(args)
    try:
        state = audit.check()
        kept = None
        if args.head:
            text = Path(args.head).read_text() if Path(args.head).is_file() else args.head
            try:
                kept = json.loads(text)
            except json.JSONDecodeError as exc:
                raise CommandError(f"--head: not the JSON of `handtune audit head`: {exc}") from None
            if not isinstance(kept, dict) or "seq" not in kept or "mac" not in kept:
                raise CommandError("--head: expected the JSON of `handtune audit head`")
        if args.json:
            out = dict(state)
            if kept is not None:
                out["head_kept"] = audit.seals.contains(kept)
            print(json.dumps(out, indent=2))
        else:
            print(f"{db.data_dir}: {state['seals']} seals, {state['audit_rows']} audit rows, "
                  f"{state['versions']} parameter versions, {state['decoders']} decoders; "
                  f"key {state['key']['file']} (id {state['key']['id']})")
            for problem in state["problems"]:
                print(f"  problem: {problem['what']}  [{problem['key']}]")
            if state["acknowledged"]:
                print(f"  {state['acknowledged']} problem(s) acknowledged earlier")
            if kept is not None:
                print(f"  exported head seal {kept.get('seq')}: "
                      + ("still in the chain" if audit.seals.contains(kept) else
                         "NOT in the chain (it was cut off or rewritten)"))
            print("verified" if state["ok"] else "FAILED: parameter changes are locked until "
                  "an admin acknowledges (POST /api/audit/acknowledge)")
            if any(p["key"] == "key:missing" for p in state["problems"]):
                print("  the server refuses to start without its key: restore the key file, "
                      f"or `handtune audit new-key --data-dir {db.data_dir} --reason TEXT`")
        ok = state["ok"] and (kept is None or audit.seals.contains(kept))
        return 0 if ok else 1
    finally:
        db.close()


def _cmd_audit_head(args: argparse.Namespace) -> int:
    db, audit = _audit_store(args)
    try:
        text = json.dumps(audit.seals.head(), indent=2)
    finally:
        db.close()
    if args.output:
        from ..files import write_atomic

        write_atomic(Path(args.output), lambda f: f.write((text + "\n").encode()))
        print(f"wrote {args.output}")
    else:
        print(text)
    return 0


def _cmd_audit_new_store(args: argparse.Namespace) -> int:
    from ..store.datadir import replace_lost_store

    done = replace_lost_store(data_dir(args), args.audit_key, by=by_cli(), reason=args.reason)
    print(f"{data_dir(args)}: the lost store's key (id {done['old_key_id']}) is kept as "
          f"{done['retired_key']}; a new store with key id {done['key_id']} begins with the "
          "audit event audit.new_store")
    return 0


def _cmd_audit_new_key(args: argparse.Namespace) -> int:
    from ..store.datadir import adopt_new_key

    done = adopt_new_key(data_dir(args), args.audit_key, by=by_cli(), reason=args.reason)
    print(f"{data_dir(args)}: continuing under a new key (id {done['key_id']}); acknowledged "
          f"{len(done['acknowledged'])} problem(s): {', '.join(done['acknowledged'])}; "
          "recorded as the audit event audit.new_key")
    return 0 if done["state"]["ok"] else 1


def add_audit_parser(commands: Any) -> None:
    """Register ``handtune audit verify|head|new-store|new-key``."""
    p = commands.add_parser("audit", help="verify the audit trail, export its head; answer a "
                                          "lost database or key")
    audit = p.add_subparsers(dest="audit_command", required=True, metavar="ACTION")
    for name, func, text in (
            ("verify", _cmd_audit_verify, "verify the trail (exit status 1 when it fails)"),
            ("head", _cmd_audit_head, "print the chain's head, to keep outside the server"),
            ("new-store", _cmd_audit_new_store, ("the database is lost but its key is "
             "there: keep the old key aside and start a new store that records the loss")),
            ("new-key", _cmd_audit_new_key, ("the key is lost but the database is there: "
             "acknowledge that and continue under a new key"))):
        q = audit.add_parser(name, help=text)
        add_data_dir(q, "the server's data directory")
        q.add_argument("--audit-key", default=None, metavar="FILE",
                       help="the key file (default: $HANDTUNE_AUDIT_KEY_FILE or DIR/audit.key)")
        if name == "verify":
            q.add_argument("--head", default=None, metavar="FILE|JSON",
                           help="an exported head: check that it is still in the chain")
            q.add_argument("--json", action="store_true", help="print the full report")
        elif name == "head":
            q.add_argument("-o", "--output", default=None, metavar="FILE")
        else:
            q.add_argument("--reason", required=True, help="why, for the audit trail")
        q.set_defaults(func=func)
