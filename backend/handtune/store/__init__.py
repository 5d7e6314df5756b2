"""The store: SQLite metadata, parameter versions, jobs and the audit log, with session and
decoder files beside the database (DESIGN.md, "Store")."""

from .audit import SOURCES, verify_chain
from .params import (
    GAIN_MAX,
    THRESHOLD_MAX,
    DofParams,
    Pair,
    ParamsError,
    ParamSet,
    defaults_for,
    from_arrays,
    params_from_dicts,
    patched,
    with_arrays,
)
from .store import Busy, NotFound, StaleVersion, Store, StoreError, session_summary

__all__ = [
    "GAIN_MAX",
    "SOURCES",
    "THRESHOLD_MAX",
    "Busy",
    "DofParams",
    "NotFound",
    "Pair",
    "ParamSet",
    "ParamsError",
    "StaleVersion",
    "Store",
    "StoreError",
    "defaults_for",
    "from_arrays",
    "params_from_dicts",
    "patched",
    "session_summary",
    "verify_chain",
    "with_arrays",
]
