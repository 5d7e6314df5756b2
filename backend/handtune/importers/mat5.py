"""What a MATLAB v5 ``.mat`` file declares, read from its tags before :func:`scipy.io.loadmat`
allocates anything (docs/formats.md, "Memory budget").

``scipy.io.whosmat`` gives each variable's class and dimensions but not what a cell array
holds, and a compressed variable can expand far beyond its size on disk. :func:`scan` walks
the file's data elements instead (decompressing compressed variables as a stream and
discarding the data), and returns for every wanted variable its class, dimensions, what
``loadmat`` will allocate for it, and for a cell array the class and dimensions of each
entry. Structs, objects, sparse matrices, function handles and opaque classes are refused.

The format: a 128-byte header (text, subsystem offset, version 0x0100, endian ``IM``/``MI``),
then data elements, each an 8-byte tag (type, byte count; a "small" element packs both into
4 bytes with up to 4 bytes of data) padded to 8 bytes; a variable is a ``miMATRIX`` element
(array flags, dimensions, name, then the data or, for a cell, one ``miMATRIX`` per entry),
optionally wrapped in a zlib-compressed ``miCOMPRESSED`` element.
"""

from __future__ import annotations

import dataclasses
import struct
import zlib
from pathlib import Path
from typing import IO

import numpy as np

HEADER_BYTES = 128
MI_MATRIX, MI_COMPRESSED = 14, 15
CLASSES = {1: "cell", 2: "struct", 3: "object", 4: "char", 5: "sparse", 6: "double",
           7: "single", 8: "int8", 9: "uint8", 10: "int16", 11: "uint16", 12: "int32",
           13: "uint32", 14: "int64", 15: "uint64", 16: "function", 17: "opaque"}
ITEMSIZE = {"double": 8, "single": 4, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2,
            "int32": 4, "uint32": 4, "int64": 8, "uint64": 8}
NUMPY_OBJECT_BYTES = 112  # one small numpy array (a cell entry) beyond its data
MAX_CELL_ITEMS = 1_000_000
MAX_CELL_CHARS = 1024  # handtune.session.MAX_NAME_CHARS
_READ = 1024**2


class MatError(ValueError):
    """The file is not a MATLAB v5 file or is malformed; the message says where."""


class TooBig(MatError):
    """A compressed variable expands beyond the limit while it is walked."""


@dataclasses.dataclass
class Variable:
    name: str
    kind: str  # a CLASSES value
    dims: tuple[int, ...]
    memory: int  # bytes loadmat allocates for it (data, the read buffer, cell entries)
    items: list[Variable] = dataclasses.field(default_factory=list)  # a cell's entries

    @property
    def size(self) -> int:
        return int(np.prod(self.dims, dtype=np.int64)) if self.dims else 0


class _Stream:
    """Bytes of the file, or of one decompressed variable, read forward; ``skip`` discards
    (seeks, in the file)."""

    def __init__(self, f: IO[bytes], end: int, limit: int | None, inflate: bool = False):
        self._f, self._end, self._limit = f, end, limit
        self._inflate = zlib.decompressobj() if inflate else None
        self._buffer = b""
        self.position = 0  # bytes consumed (decompressed ones when inflating)
        self._produced = 0

    def _more(self) -> bytes:
        if self._inflate is None:
            left = self._end - self._f.tell()
            return self._f.read(min(_READ, left)) if left > 0 else b""
        try:
            while True:
                if self._inflate.unconsumed_tail:
                    data = self._inflate.decompress(self._inflate.unconsumed_tail, _READ)
                else:
                    left = self._end - self._f.tell()
                    if left <= 0 or self._inflate.eof:
                        return b"" if self._inflate.eof else self._inflate.flush()
                    data = self._inflate.decompress(self._f.read(min(_READ, left)), _READ)
                if data:
                    return data
        except zlib.error as exc:
            raise MatError(f"corrupt compressed data ({exc})") from None

    def _fill(self, n: int) -> None:
        while len(self._buffer) < n:
            data = self._more()
            if not data:
                raise MatError(f"the file ends early (a variable wants {n - len(self._buffer)} "
                               f"more bytes at byte {self.position + len(self._buffer)})")
            self._produced += len(data)
            if self._limit is not None and self._produced > self._limit:
                raise TooBig(f"a compressed variable expands to more than {self._limit} bytes")
            self._buffer += data

    def read(self, n: int) -> bytes:
        self._fill(n)
        out, self._buffer = self._buffer[:n], self._buffer[n:]
        self.position += n
        return out

    def skip(self, n: int) -> None:
        if self._inflate is None:
            held = min(n, len(self._buffer))
            self._buffer = self._buffer[held:]
            if n - held > self._end - self._f.tell():
                raise MatError(f"the file ends early (a variable wants {n - held} more bytes)")
            self._f.seek(n - held, 1)
            self.position += n
            return
        while n > 0:
            step = min(n, _READ)
            self.read(step)
            n -= step


def scan(path: str | Path, wanted: set[str] | None = None, limit: int | None = None,
         strings: set[str] | None = None) -> tuple[list[str], dict[str, Variable]]:
    """Every variable's name, and what the ``wanted`` ones (None: all) hold.

    ``limit`` bounds the bytes one compressed variable may decompress to while it is walked.
    A cell array is allowed only for a variable in ``strings`` (None: any), and then only with
    char entries of at most ``MAX_CELL_CHARS`` characters: anything else is refused from the
    entry's header, before its data is read.

    Raises:
        MatError: not a v5 file, a malformed or truncated one, or an unsupported class.
    """
    path = Path(path)
    size = path.stat().st_size
    names: list[str] = []
    found: dict[str, Variable] = {}
    with open(path, "rb") as f:
        header = f.read(HEADER_BYTES)
        if len(header) == 0:
            raise MatError("empty file (0 bytes)")
        if len(header) < HEADER_BYTES:
            raise MatError(f"not a MATLAB file: {len(header)} bytes, shorter than the "
                           f"{HEADER_BYTES}-byte MATLAB v5 header")
        endian = {b"IM": "<", b"MI": ">"}.get(header[126:128])
        if endian is None or not header.startswith(b"MATLAB"):
            raise MatError("not a MATLAB file (no MATLAB v5 header; a v7.3 file is HDF5)")
        while f.tell() < size:
            start = f.tell()
            raw = f.read(8)
            if len(raw) < 8:
                raise MatError(f"the file ends early (a partial tag at byte {start})")
            kind, nbytes, _ = _parse_tag(raw, endian)
            body_end = start + 8 + nbytes
            if body_end > size:
                raise MatError(f"the variable at byte {start} declares {nbytes} bytes, past the "
                               f"end of the file ({size} bytes): an incomplete file?")
            if kind not in (MI_MATRIX, MI_COMPRESSED):
                raise MatError(f"byte {start}: data element of type {kind} at the top level "
                               "(a variable is a matrix)")

            def open_variable(start: int = start, kind: int = kind, nbytes: int = nbytes,
                              body_end: int = body_end) -> tuple[_Stream, int]:
                f.seek(start + 8)
                if kind == MI_MATRIX:
                    return _Stream(f, body_end, None), nbytes
                stream = _Stream(f, body_end, limit, inflate=True)
                inner, inner_bytes, _ = _tag(stream, endian)
                if inner != MI_MATRIX:
                    raise MatError(f"byte {start}: a compressed element holding type {inner}")
                return stream, inner_bytes

            stream, inner_bytes = open_variable()
            if inner_bytes:
                name = _matrix_head(stream, endian)[2]
                names.append(name)
                if wanted is None or name in wanted:
                    stream, _ = open_variable()  # from its start again, now with its data
                    cells = "any" if strings is None else "strings" if name in strings else "none"
                    try:
                        found[name] = _matrix(stream, endian, name, depth=0, cells=cells)
                    except TooBig as exc:
                        raise TooBig(f"{name}: {exc}") from None
            f.seek(body_end + (_pad(nbytes) if kind == MI_MATRIX else 0))
    return names, found


def _pad(n: int) -> int:
    return (8 - n % 8) % 8


def _tag(stream: _Stream, endian: str) -> tuple[int, int, bytes | None]:
    return _parse_tag(stream.read(8), endian)


def _parse_tag(raw: bytes, endian: str) -> tuple[int, int, bytes | None]:
    first, second = struct.unpack(f"{endian}II", raw)
    if first >> 16:  # small data element: type and size in 4 bytes, data in the next 4
        n = first >> 16
        if n > 4:
            raise MatError(f"a small data element of {n} bytes (at most 4)")
        return first & 0xFFFF, n, raw[4 : 4 + n]
    return first, second, None


def _element(stream: _Stream, endian: str) -> bytes:
    _, n, small = _tag(stream, endian)
    if small is not None:
        return small
    if n > 64 * 1024:
        raise MatError(f"a header element of {n} bytes")
    data = stream.read(n)
    stream.skip(_pad(n))
    return data


def _matrix_head(stream: _Stream, endian: str) -> tuple[str, tuple[int, ...], str, bool]:
    flags = _element(stream, endian)
    if len(flags) < 4:
        raise MatError("array flags too short")
    word = struct.unpack(f"{endian}I", flags[:4])[0]
    kind = CLASSES.get(word & 0xFF, f"class {word & 0xFF}")
    dims_raw = _element(stream, endian)
    if len(dims_raw) % 4 or not dims_raw:
        raise MatError("malformed dimensions")
    dims = tuple(int(d) for d in struct.unpack(f"{endian}{len(dims_raw) // 4}i", dims_raw))
    if any(d < 0 for d in dims):
        raise MatError(f"negative dimensions {dims}")
    name = _element(stream, endian).decode("latin-1")
    return kind, dims, name, bool(word & 0x0800)


def _matrix(stream: _Stream, endian: str, name: str, depth: int,
            cells: str = "any") -> Variable:
    """One miMATRIX. ``cells``: ``"any"``, ``"strings"`` (a cell array's entries must be
    strings) or ``"none"`` (no cell array here)."""
    kind, dims, own, complex_ = _matrix_head(stream, endian)
    where = name if depth == 0 else f"{name} (a cell entry)"
    size = int(np.prod(dims, dtype=np.int64))
    if depth > 0 and cells == "strings" and size and kind != "char":
        raise MatError(f"{name}: a cell entry is a {kind} array of {dims} (expected a string)")
    if depth > 0 and cells == "strings" and kind == "char" and size > MAX_CELL_CHARS:
        raise MatError(f"{name}: a cell entry holds {size} characters, more than the "
                       f"{MAX_CELL_CHARS} allowed")
    if kind in ITEMSIZE:
        memory = 0
        for _ in range(2 if complex_ else 1):
            _, n, small = _tag(stream, endian)
            if small is None:
                stream.skip(n + _pad(n))
            memory += n + size * ITEMSIZE[kind]
        return Variable(own or name, kind, dims, memory)
    if kind == "char":
        _, n, small = _tag(stream, endian)
        if small is None:
            stream.skip(n + _pad(n))
        return Variable(own or name, kind, dims, n + 4 * size)
    if kind == "cell":
        if depth > 0:
            raise MatError(f"{where}: a cell array inside a cell array is not supported")
        if cells == "none":
            raise MatError(f"{name}: a cell array of {size} entries (expected a numeric "
                           "matrix; cell arrays hold strings)")
        if size > MAX_CELL_ITEMS:
            raise MatError(f"{where}: a cell array of {size} entries, more than the "
                           f"{MAX_CELL_ITEMS} allowed")
        items = []
        for _ in range(size):
            tag, n, _ = _tag(stream, endian)
            if tag != MI_MATRIX:
                raise MatError(f"{where}: a cell entry of data type {tag}")
            if n == 0:
                items.append(Variable(name, "double", (0, 0), 0))
                continue
            begin = stream.position
            items.append(_matrix(stream, endian, name, depth + 1, cells=cells))
            rest = begin + n - stream.position
            if rest < 0:
                raise MatError(f"{where}: a cell entry longer than its {n} declared bytes")
            stream.skip(rest)
        memory = size * (8 + NUMPY_OBJECT_BYTES) + sum(item.memory for item in items)
        return Variable(own or name, kind, dims, memory, items)
    raise MatError(f"{where}: MATLAB {kind} arrays are not supported (save plain numeric "
                   "arrays, char arrays or cell arrays of strings)")
