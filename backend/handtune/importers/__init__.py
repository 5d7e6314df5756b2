"""Importers: the files people have -> training sessions.

:func:`import_file` dispatches on a format name (:data:`FORMATS`):

- ``"raw"``: a raw session ``.npz`` (:mod:`handtune.features.raw`), turned into 30 Hz features.
- ``"mat"``: a MATLAB ``.mat`` holding either the keys of format 1 (``features``,
  ``kinematics``, ``rate_hz``, ``trial_bounds``, ``channel_kinds``, ``dof_names`` and the
  optional ones; ``trial_bounds`` 0-based ``[start, stop)`` sample indices, as in the ``.npz``)
  or the keys of the raw format (``emg``, ``neural``, ``spike_times``, ...). Version 5 files
  are read by :func:`scipy.io.loadmat`; version 7.3 (HDF5) files by h5py, MATLAB's
  column-major layout undone (a MATLAB ``N x 32`` matrix is an ``(N, 32)`` array) and large raw
  signals read in row chunks. Strings may be char matrices or cell arrays of char; ``meta`` is a
  JSON string.
- ``"ninapro"``: a NinaPro DB1/DB2 exercise file (:func:`import_ninapro`).

Every importer returns a validated :class:`~handtune.session.Session` or raises
:class:`ImportFormatError` (a :class:`~handtune.session.SessionError`) naming the key.

Modules, one concept each: :mod:`.errors` (:class:`ImportFormatError`), :mod:`.matlab`
(reading ``.mat`` variables under the memory budget), :mod:`.mat` (:func:`import_mat`) and
:mod:`.ninapro` (:func:`import_ninapro`); their public names are re-exported here. See
``docs/design.md``, "Architecture" (``importers``), and ``docs/formats.md``, "Other importers"
and "Memory budget".
"""

from __future__ import annotations

import os

from handtune.features import raw_to_session
from handtune.importers.errors import ImportFormatError
from handtune.importers.mat import FORMAT1_KEYS, Progress, import_mat
from handtune.importers.matlab import MAX_MAT_BYTES
from handtune.importers.ninapro import NINAPRO_CITATION, NINAPRO_DB1_E1, import_ninapro
from handtune.session import DEFAULT_MEMORY_BYTES, Session

__all__ = [
    "FORMAT1_KEYS", "FORMATS", "MAX_MAT_BYTES", "NINAPRO_CITATION", "NINAPRO_DB1_E1",
    "ImportFormatError", "Progress", "import_file", "import_mat", "import_ninapro",
]

FORMATS = ("mat", "ninapro", "raw")


def import_file(
    format: str, path: str | os.PathLike[str], progress: Progress | None = None, *,
    memory_bytes: int | None = DEFAULT_MEMORY_BYTES, stream_bytes: int | None = None,
) -> Session:
    """Import ``path`` as ``format`` (one of :data:`FORMATS`). ``memory_bytes`` bounds what the
    import allocates, ``stream_bytes`` the raw signal streamed through the filters
    (docs/formats.md, "Memory budget"): beyond them :class:`~handtune.session.TooLarge`."""
    limits = {"memory_bytes": memory_bytes, "stream_bytes": stream_bytes}
    if format == "raw":
        return raw_to_session(path, progress, **limits)
    if format == "mat":
        return import_mat(path, progress, **limits)
    if format == "ninapro":
        session = import_ninapro(path, memory_bytes=memory_bytes)
        if progress is not None:
            progress(1.0)
        return session
    raise ImportFormatError(f"format: unknown format {format!r} (expected one of {FORMATS})")
