"""What the command modules share: the user-facing error and the score table."""

from __future__ import annotations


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
