"""Training sessions: the data model and its file format 1.

A session is what the participant produced while mimicking cued hand movements: feature
samples (firing rates, EMG MAV) at ``rate_hz`` beside the cued kinematics, cut into trials.
See ``docs/design.md``, "Training session file (format 1)" and "Trial segments", and
``docs/formats.md``.

One module each, imported in one direction (file → budget → checks; model above them all),
re-exported here:

- :mod:`.model`: :class:`Session` (its derived views and :meth:`Session.save`) and
  :func:`load_session`;
- :mod:`.checks`: :class:`SessionError` and what the arrays must be, with
  :func:`check_trainable`;
- :mod:`.budget`: the memory budget (:class:`MemoryPlan`, :class:`TooLarge`,
  :func:`plan_format1`);
- :mod:`.file`: the ``.npz`` on disk (its keys, reading its members,
  :func:`compact_dtype`, :func:`store_uncompressed`).
"""

from ..movements import DOF_NAMES
from .budget import (
    DEFAULT_MAX_BYTES,
    DEFAULT_MEMORY_BYTES,
    PY_STR_BYTES,
    MemoryPlan,
    TooLarge,
    human_bytes,
    plan_format1,
)
from .checks import (
    CHANNEL_KINDS,
    CHUNK_ELEMENTS,
    MAX_META_CHARS,
    MAX_NAME_CHARS,
    SessionError,
    check_trainable,
)
from .file import (
    FORMAT_VERSION,
    MAX_ZIP_MEMBERS,
    OPTIONAL_KEYS,
    REQUIRED_KEYS,
    check_zip_members,
    compact_dtype,
    not_a_zip,
    parse_meta,
    store_uncompressed,
    zip_members,
)
from .model import RATE_HZ, Session, load_session

__all__ = [
    "CHANNEL_KINDS", "CHUNK_ELEMENTS", "DEFAULT_MAX_BYTES", "DEFAULT_MEMORY_BYTES", "DOF_NAMES",
    "FORMAT_VERSION", "MAX_META_CHARS", "MAX_NAME_CHARS", "MAX_ZIP_MEMBERS", "OPTIONAL_KEYS",
    "PY_STR_BYTES", "RATE_HZ", "REQUIRED_KEYS", "MemoryPlan", "Session", "SessionError",
    "TooLarge", "check_trainable", "check_zip_members", "compact_dtype", "human_bytes",
    "load_session", "not_a_zip", "parse_meta", "plan_format1", "store_uncompressed",
    "zip_members",
]
