"""The importers' one error: :class:`ImportFormatError`, a
:class:`~handtune.session.SessionError` naming the file, the key and the problem (the API
answers it 422). See ``docs/formats.md``, "Other importers".
"""

from __future__ import annotations

from handtune.session import SessionError

__all__ = ["ImportFormatError"]


class ImportFormatError(SessionError):
    """A file to import is malformed; the message names the file, the key and the problem."""
