"""The ``handtune`` command: simulate, train, evaluate, optimise, study, serve, ...

Each subcommand is a small function that parses nothing itself and calls the library; the
formulas live in ``decoder/`` and ``evaluate/``. The commands live by concern:
:mod:`.sessions` (simulate, features, import, train), :mod:`.tuning` (evaluate, optimize,
frontier), :mod:`.study`, :mod:`.server` (serve, demo), :mod:`.audit` and :mod:`.users`; each
registers its subcommands with an ``add_*_parser`` function, called here in the order
``handtune --help`` lists them. Building the parser imports no numeric module beyond the
session file's.
"""

from __future__ import annotations

import argparse
import sys

from ..errors import Refused
from ..session import SessionError
from .audit import add_audit_parser
from .common import CommandError
from .exports import add_exports_parser
from .server import add_demo_parser, add_serve_parser
from .sessions import (
    add_features_parser,
    add_import_parser,
    add_simulate_parser,
    add_train_parser,
)
from .study import add_study_parser
from .tuning import (
    DEFAULT_OBJECTIVE,
    OBJECTIVES,
    add_evaluate_parser,
    add_frontier_parser,
    add_optimize_parser,
)
from .users import UsersError, add_users_parser

__all__ = [
    "DEFAULT_OBJECTIVE",
    "OBJECTIVES",
    "CommandError",
    "UsersError",
    "build_parser",
    "main",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="handtune", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (
        add_simulate_parser,
        add_train_parser,
        add_study_parser,
        add_evaluate_parser,
        add_optimize_parser,
        add_frontier_parser,
        add_serve_parser,
        add_audit_parser,
        add_demo_parser,
        add_features_parser,
        add_import_parser,
        add_users_parser,
        add_exports_parser,
    ):
        add(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args.func(args)
    except (SessionError, CommandError, UsersError, Refused, ValueError,
            OSError) as exc:  # OSError: files
        print(f"handtune: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        # A data directory the store refused; imported here, as a command that uses the store
        # has imported it already (building the parser must not).
        from ..store.errors import StoreError

        if not isinstance(exc, StoreError):
            raise
        print(f"handtune: error: {exc}", file=sys.stderr)
        return 2
    return status if isinstance(status, int) else 0
