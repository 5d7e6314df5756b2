"""Files beside the database: read-only memory maps into stored sessions.

The store keeps every session file uncompressed (``ZIP_STORED``, as :meth:`Session.save`
writes it), so an array inside the ``.npz`` can be mapped straight from disk: a plot of a
720-channel session touches only the rows it shows and the server never holds sessions in
memory.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

_LOCAL_HEADER = 30  # fixed part of a zip local file header


def is_stored(path: Path) -> bool:
    """True when every member of the zip at ``path`` is uncompressed (mappable)."""
    with zipfile.ZipFile(path) as archive:
        return all(info.compress_type == zipfile.ZIP_STORED for info in archive.infolist())


def map_member(path: Path, key: str) -> np.ndarray:
    """Read-only memory map of array ``key`` of the uncompressed ``.npz`` at ``path``.

    Raises:
        KeyError: no such member; ValueError: the member is compressed.
    """
    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo(f"{key}.npy")
        if info.compress_type != zipfile.ZIP_STORED:
            raise ValueError(f"{key}: member is compressed, cannot be mapped")
        with open(path, "rb") as f:
            f.seek(info.header_offset)
            local = f.read(_LOCAL_HEADER)
            name_len = int.from_bytes(local[26:28], "little")
            extra_len = int.from_bytes(local[28:30], "little")
            start = info.header_offset + _LOCAL_HEADER + name_len + extra_len
            f.seek(start)
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
            else:
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
            offset = f.tell()
    if int(np.prod(shape)) == 0:
        return np.zeros(shape, dtype=dtype)
    return np.memmap(
        path, dtype=dtype, mode="r", offset=offset, shape=shape, order="F" if fortran else "C"
    )
