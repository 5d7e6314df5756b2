"""``handtune users``: add, list, disable, enable and set passwords of accounts in a data
directory (docs/security.md, "Accounts"). Works beside a running server: it notices within a
second. A directory without a store is refused, and nothing is made (handtune.store.datadir). Every change is an audit event with source ``cli`` and the operating-system user as
actor (no account signed in)."""

from __future__ import annotations

import argparse
import getpass
import sys
from typing import Any

from ..errors import Refused
from .common import add_data_dir, by_cli, data_dir

ROLES = ("admin", "clinician", "viewer")


class UsersError(Exception):
    """A refused command: printed as ``handtune: error: ...``."""


def _repository(args: argparse.Namespace) -> Any:
    """The accounts of an existing store: a directory without one, a key without its
    database or a sealed database without its key is refused before anything is made."""
    from ..store.audit import AuditLog
    from ..store.datadir import open_database
    from ..store.seals import Seals
    from ..store.users import UserRepository

    db = open_database(data_dir(args), args.audit_key, create=False)
    try:
        return db, UserRepository(db, AuditLog(db, Seals(db, args.audit_key)))
    except BaseException:
        db.close()
        raise


def _by() -> dict[str, Any]:
    return by_cli()


def _password(args: argparse.Namespace, username: str) -> str:
    from ..passwords import check_new_password

    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\r\n")
    elif sys.stdin.isatty():
        password = getpass.getpass(f"new password for {username}: ")
        if getpass.getpass("again: ") != password:
            raise UsersError("the two passwords differ")
    else:
        raise UsersError("no terminal to ask for the password: pass --password-stdin and "
                         "give it on standard input")
    return check_new_password(password, username)


def _run(args: argparse.Namespace, action: Any) -> None:
    db, users = _repository(args)
    try:
        action(users)
    except Refused as exc:
        raise UsersError(str(exc)) from None
    except LookupError as exc:
        raise UsersError(str(exc).strip('"')) from None
    finally:
        db.close()


def _cmd_add(args: argparse.Namespace) -> None:
    from ..passwords import hash_password
    from ..store.users import check_username

    def add(users: Any) -> None:
        check_username(args.name)
        digest = hash_password(_password(args, args.name))
        row = users.add(args.name, args.role, digest, by=_by())
        print(f"added {row['username']} ({row['role']})")

    _run(args, add)


def _cmd_list(args: argparse.Namespace) -> None:
    def show(users: Any) -> None:
        rows = users.all()
        tokens = users.tokens()
        if not rows:
            print("no accounts yet (the first `handtune serve` makes admin)")
            return
        print(f"{'USER':<24} {'ROLE':<10} {'STATE':<9} {'PASSWORD':<9} {'TOKENS':>6}  CREATED")
        for r in rows:
            active = sum(1 for t in tokens if t["username"] == r["username"] and not t["revoked"])
            print(f"{r['username']:<24} {r['role']:<10} "
                  f"{'disabled' if r['disabled'] else 'enabled':<9} "
                  f"{'set' if r['password_set'] else 'none':<9} {active:>6}  {r['created']}")

    _run(args, show)


def _cmd_disable(args: argparse.Namespace, disabled: bool = True) -> None:
    def change(users: Any) -> None:
        row = users.update(args.name, disabled=disabled, by=_by(),
                           reason="disabled with handtune users" if disabled else
                           "enabled with handtune users")
        print(f"{row['username']}: {'disabled (its sessions ended, its tokens refused)' if disabled else 'enabled'}")

    _run(args, change)


def _cmd_passwd(args: argparse.Namespace) -> None:
    from ..passwords import hash_password

    def change(users: Any) -> None:
        users.get(args.name)  # 404 before asking for a password
        digest = hash_password(_password(args, args.name))
        users.update(args.name, password_hash=digest, by=_by(),
                     reason="password set with handtune users")
        print(f"{args.name}: password set (its browser sessions ended)")

    _run(args, change)


def add_users_parser(commands: Any) -> None:
    """Register ``handtune users ...`` on the main parser's subcommands."""
    p = commands.add_parser("users", help="manage accounts: add, list, disable, passwd")
    actions = p.add_subparsers(dest="users_command", required=True, metavar="ACTION")

    def common(q: argparse.ArgumentParser) -> None:
        add_data_dir(q, "the server's data directory, which must hold its store")
        q.add_argument("--audit-key", default=None, metavar="FILE",
                       help="the audit key file (default: $HANDTUNE_AUDIT_KEY_FILE or "
                            "DIR/audit.key)")

    q = actions.add_parser("add", help="add an account")
    q.add_argument("name", metavar="NAME")
    q.add_argument("--role", required=True, choices=ROLES)
    q.add_argument("--password-stdin", action="store_true",
                   help="read the password from standard input (one line)")
    common(q)
    q.set_defaults(func=_cmd_add)

    q = actions.add_parser("list", help="list the accounts")
    common(q)
    q.set_defaults(func=_cmd_list)

    q = actions.add_parser("disable", help="disable an account (its sessions end at once)")
    q.add_argument("name", metavar="NAME")
    common(q)
    q.set_defaults(func=_cmd_disable)

    q = actions.add_parser("enable", help="enable a disabled account again")
    q.add_argument("name", metavar="NAME")
    common(q)
    q.set_defaults(func=lambda args: _cmd_disable(args, disabled=False))

    q = actions.add_parser("passwd", help="set an account's password")
    q.add_argument("name", metavar="NAME")
    q.add_argument("--password-stdin", action="store_true",
                   help="read the password from standard input (one line)")
    common(q)
    q.set_defaults(func=_cmd_passwd)
