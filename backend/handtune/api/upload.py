"""Streaming multipart upload: the ``file`` field goes to disk chunk by chunk, never whole
in memory, and the body is cut off once it exceeds the size cap; an upload that sends nothing
for ``idle_s`` is dropped (408), a full disk is a 507. On any failure the file is removed."""

from __future__ import annotations

import asyncio
import dataclasses
import re
import unicodedata
from pathlib import Path
from typing import IO

from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.requests import ClientDisconnect, Request

from .errors import ApiError, out_of_space, storage_full
from .text import ascii_int

MULTIPART_SLACK = 64 * 1024  # boundaries, part headers and small fields around the file
OTHER_FIELDS_MAX = 64 * 1024


@dataclasses.dataclass(frozen=True)
class Upload:
    path: Path
    filename: str  # sanitised, for display only; the store chooses the stored name
    size: int


def safe_name(filename: str | None) -> str:
    """A display name: the last path component, printable, at most 128 characters. The
    stored file is never named after it, so a traversal like ``../../x`` cannot escape."""
    name = (filename or "").replace("\\", "/").rsplit("/", 1)[-1]
    name = unicodedata.normalize("NFKC", name)
    name = "".join(ch for ch in name if ch.isprintable())
    name = re.sub(r"[^\w.\- ()+]", "_", name).strip(" .")
    return name[:128] or "upload"


def _size_error(limit: int) -> ApiError:
    return ApiError(413, f"file: the upload is larger than the {limit} bytes allowed "
                         "(settings.upload_max_bytes)")


async def receive_upload(request: Request, dest: Path, *, max_bytes: int,
                         field: str = "file", idle_s: float | None = None) -> Upload:
    """Stream the multipart body of ``request`` and write form field ``field`` to ``dest``.

    Raises:
        ApiError: 415 not multipart, 413 too large (declared or actual), 422 no such field,
        an empty file or a malformed or incomplete body, 408 nothing received for ``idle_s``
        seconds, 400 the client went away mid-body, 507 the disk is full. ``dest`` is
        removed on any failure.
    """
    content_type, options = parse_options_header(request.headers.get("content-type", ""))
    if content_type != b"multipart/form-data":
        shown = content_type.decode("latin-1") or "none"
        raise ApiError(415, f"content-type: expected multipart/form-data with a '{field}' "
                            f"field, got {shown}")
    boundary = options.get(b"boundary")
    if not boundary:
        raise ApiError(415, "content-type: multipart/form-data without a boundary")
    declared = request.headers.get("content-length")
    total: int | None = None
    if declared is not None:
        size = total = ascii_int(declared)
        if size is None:
            raise ApiError(400, f"content-length: not a number: {declared!r}")
        if size > max_bytes + MULTIPART_SLACK:
            raise ApiError(413, f"content-length: {size} bytes declared, more than the "
                                f"{max_bytes} allowed (settings.upload_max_bytes)")

    state: dict = {"headers": [], "field": b"", "value": b"", "target": None, "size": 0,
                   "other": 0, "filename": None, "found": False, "ended": False}
    out: list[IO[bytes]] = []

    def on_part_begin() -> None:
        state["headers"] = []
        state["target"] = None

    def on_header_field(data: bytes, start: int, end: int) -> None:
        state["field"] += data[start:end]

    def on_header_value(data: bytes, start: int, end: int) -> None:
        state["value"] += data[start:end]

    def on_header_end() -> None:
        state["headers"].append((state["field"].lower(), state["value"]))
        state["field"], state["value"] = b"", b""

    def on_headers_finished() -> None:
        headers = dict(state["headers"])
        _, disposition = parse_options_header(headers.get(b"content-disposition", b""))
        name = disposition.get(b"name", b"").decode("utf-8", "replace")
        if name == field and state["found"]:
            raise ApiError(422, f"{field}: given twice; send one file per upload")
        if name == field:
            state["found"] = True
            raw = disposition.get(b"filename")
            state["filename"] = raw.decode("utf-8", "replace") if raw is not None else None
            out.append(open(dest, "wb"))  # noqa: SIM115 - closed in receive_upload's finally
            state["target"] = out[0]

    def on_part_data(data: bytes, start: int, end: int) -> None:
        n = end - start
        target = state["target"]
        if target is None:
            state["other"] += n
            if state["other"] > OTHER_FIELDS_MAX:
                raise ApiError(413, f"body: form fields besides '{field}' exceed "
                                    f"{OTHER_FIELDS_MAX} bytes")
            return
        state["size"] += n
        if state["size"] > max_bytes:
            raise _size_error(max_bytes)
        target.write(data[start:end])

    def on_part_end() -> None:
        state["target"] = None

    def on_end() -> None:
        state["ended"] = True

    parser = MultipartParser(boundary, {
        "on_part_begin": on_part_begin, "on_header_field": on_header_field,
        "on_header_value": on_header_value, "on_header_end": on_header_end,
        "on_headers_finished": on_headers_finished, "on_part_data": on_part_data,
        "on_part_end": on_part_end, "on_end": on_end,
    })
    received = 0

    def of_total() -> str:
        return f"{received} of {total if total is not None else 'an unknown number of'} bytes"

    try:
        try:
            stream = request.stream().__aiter__()
            while True:
                try:
                    chunk = await asyncio.wait_for(stream.__anext__(), idle_s)
                except StopAsyncIteration:
                    break
                except TimeoutError:
                    raise ApiError(408, f"body: nothing received for {idle_s:g} s after "
                                        f"{of_total()}; the upload was dropped "
                                        "(settings.upload_idle_s)") from None
                if chunk:
                    received += len(chunk)
                    parser.write(chunk)
            parser.finalize()
        except ApiError:
            raise
        except ClientDisconnect:
            raise ApiError(400, f"body: incomplete upload ({of_total()}): the client "
                                "stopped sending") from None
        except OSError as exc:
            if out_of_space(exc):
                raise storage_full(exc, f"{field}: writing the upload") from None
            raise
        except Exception as exc:  # noqa: BLE001 - the parser's own errors: a malformed body
            raise ApiError(422, f"body: malformed multipart data ({exc})") from None
        finally:
            for f in out:
                try:
                    f.close()
                except OSError as exc:  # the last buffered bytes did not fit either
                    if not out_of_space(exc):
                        raise
                    raise storage_full(exc, f"{field}: writing the upload") from None
        if not state["found"]:
            raise ApiError(422, f"{field}: missing form field (send the session as "
                                f"multipart field '{field}')")
        if not state["ended"]:
            raise ApiError(422, f"body: incomplete upload ({of_total()}): the multipart body "
                                "ended before its closing boundary (truncated upload)")
        if state["size"] == 0:
            raise ApiError(422, f"{field}: empty file (0 bytes) in "
                                f"{safe_name(state['filename'])!r}")
    except BaseException:
        dest.unlink(missing_ok=True)
        raise
    return Upload(dest, safe_name(state["filename"]), state["size"])
