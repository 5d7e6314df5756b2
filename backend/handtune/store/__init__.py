"""The store: SQLite metadata, parameter versions, jobs and the audit log, with session and
decoder files beside the database (docs/design.md, "Store").

:class:`Store` is the one object callers make; it composes a :class:`Database` and the
repositories of :mod:`.sessions`, :mod:`.decoders`, :mod:`.parameters`, :mod:`.audit`,
:mod:`.jobs` and :mod:`.users`.
"""

from .audit import SOURCES, AuditLog, verify_chain
from .datadir import KeyLost, NoStore, StoreLost
from .db import Database
from .decoders import DecoderRepository
from .errors import Busy, NotFound, StaleVersion, StoreError
from .jobs import JobRepository
from .parameters import ParameterRepository
from .sessions import SessionRepository, session_summary
from .store import Store
from .users import ROLES, UserRepository, secret_hash

__all__ = [
    "ROLES",
    "SOURCES",
    "AuditLog",
    "Busy",
    "Database",
    "DecoderRepository",
    "JobRepository",
    "KeyLost",
    "NoStore",
    "NotFound",
    "ParameterRepository",
    "SessionRepository",
    "StaleVersion",
    "Store",
    "StoreError",
    "StoreLost",
    "UserRepository",
    "secret_hash",
    "session_summary",
    "verify_chain",
]
