"""What the command modules share: the user-facing error, the score table, the data
directory and who acts."""

from __future__ import annotations

import argparse
import getpass
import os
from pathlib import Path
from typing import Any


class CommandError(Exception):
    """A user-facing failure: printed as ``handtune: error: ...``, exit status 2."""


def _number(value: float | None, digits: int = 4) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def _score_table(rows: list[tuple[str, dict]]) -> list[str]:
    lines = [f"  {'':<14} {'intended RMSE':>14} {'unintended RMSE':>16} {'hold (s)':>9}"]
    for label, s in rows:
        lines.append(
            f"  {label:<14} {_number(s['intended_rmse']):>14} "
            f"{_number(s['unintended_rmse']):>16} {_number(s.get('hold_s'), 2):>9}"
        )
    return lines


def add_data_dir(parser: argparse.ArgumentParser, text: str) -> None:
    """``--data-dir DIR``: given, else ``$HANDTUNE_DATA_DIR``, else ``sessions/``
    (:func:`data_dir`)."""
    parser.add_argument("--data-dir", default=None, metavar="DIR",
                        help=f"{text} (default: $HANDTUNE_DATA_DIR, else sessions/)")


def data_dir(args: argparse.Namespace) -> Path:
    """The data directory a command works on: ``--data-dir``, ``$HANDTUNE_DATA_DIR`` or
    ``sessions``."""
    from ..store.datadir import DATA_DIR_ENV, DEFAULT_DATA_DIR

    given = getattr(args, "data_dir", None) or os.environ.get(DATA_DIR_ENV) or DEFAULT_DATA_DIR
    return Path(given)


def by_cli() -> dict[str, Any]:
    """Who acts from the command line, for an audit event: the operating-system user as actor,
    no account signed in."""
    try:
        who = getpass.getuser()
    except (KeyError, OSError):  # no user name in the environment (a container without passwd)
        who = "unknown"
    return {"actor": f"cli:{who}", "user": None, "source": "cli", "note": None}
