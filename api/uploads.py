"""Receiving a multipart upload straight into the data folder: hashed and size-checked as it streams.

Starlette's form parser spools each file to a temporary file first (twice the disk
traffic); parsing `request.stream()` with python-multipart writes the file once.
"""

from __future__ import annotations

import fcntl
import hashlib
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path

from python_multipart.multipart import MultipartParser, parse_options_header

MAX_FIELD_BYTES = 1 << 20  # a form field (camera JSON, episode ranges, task) is small
MAX_HEADER_BYTES = 64 << 10  # a part header carries the client's file name, which may be long; it is cut for display


class UploadError(ValueError):
    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


@dataclass
class ReceivedUpload:
    path: Path | None = None  # the file part, on disk
    filename: str = ""
    size: int = 0
    sha256: str = ""
    fields: dict[str, str] = field(default_factory=dict)


async def receive_upload(content_type: str, chunks: AsyncIterator[bytes], destination: Path, max_bytes: int,
                         file_field: str = "file") -> ReceivedUpload:
    """Parses a multipart body: the `file_field` part goes to `destination`, other parts into `fields`.

    Raises UploadError 413 past `max_bytes` of file, 415 for a body that is not multipart,
    422 for a malformed one or one without the file. `destination` is removed on any error.
    """
    kind, options = parse_options_header(content_type)
    if kind != b"multipart/form-data" or b"boundary" not in options:
        raise UploadError(415, "send the upload as multipart/form-data")
    sink = _Sink(destination, max_bytes, file_field)
    parser = MultipartParser(options[b"boundary"], sink.callbacks(), max_header_size=MAX_HEADER_BYTES)
    try:
        async for chunk in chunks:
            parser.write(chunk)
        parser.finalize()
        if sink.result.path is None:
            raise UploadError(422, f"the form has no '{file_field}' part; attach the video as '{file_field}'")
    except UploadError:
        sink.discard()
        raise
    except Exception as e:  # python-multipart raises its own errors on malformed bodies
        sink.discard()
        raise UploadError(422, f"malformed multipart body ({e})") from None
    finally:
        sink.close()
    sink.result.sha256 = sink.hash.hexdigest()
    return sink.result


class _Sink:
    """python-multipart callbacks: collects one part's headers, then routes its bytes."""

    def __init__(self, destination: Path, max_bytes: int, file_field: str):
        self.destination, self.max_bytes, self.file_field = destination, max_bytes, file_field
        self.result, self.hash = ReceivedUpload(), hashlib.sha256()
        self.file = None
        self.headers: dict[bytes, bytes] = {}
        self.header_field = b""
        self.header_value = b""
        self.name = ""
        self.value = bytearray()

    def callbacks(self) -> dict:
        return {"on_part_begin": self._part_begin, "on_header_field": self._header_field,
                "on_header_value": self._header_value, "on_header_end": self._header_end,
                "on_headers_finished": self._headers_finished, "on_part_data": self._part_data,
                "on_part_end": self._part_end}

    def _part_begin(self):
        self.headers, self.header_field, self.header_value, self.value = {}, b"", b"", bytearray()

    def _header_field(self, data, start, end):
        self.header_field += data[start:end]

    def _header_value(self, data, start, end):
        self.header_value += data[start:end]

    def _header_end(self):
        self.headers[self.header_field.lower()] = self.header_value
        self.header_field, self.header_value = b"", b""

    def _headers_finished(self):
        _, options = parse_options_header(self.headers.get(b"content-disposition", b""))
        self.name = options.get(b"name", b"").decode("utf-8", "replace")
        if self.name == self.file_field:
            if self.file is not None:
                raise UploadError(422, f"the form has more than one '{self.file_field}' part; send one video")
            self.result.filename = options.get(b"filename", b"").decode("utf-8", "replace")
            self.result.path = self.destination
            self.file = open(self.destination, "wb")
            # Held while the upload streams: a starting API deletes only parts nobody holds.
            fcntl.flock(self.file, fcntl.LOCK_EX)

    def _part_data(self, data, start, end):
        if self.name != self.file_field:
            self.value += data[start:end]
            if len(self.value) > MAX_FIELD_BYTES:
                raise UploadError(413, f"the form field '{self.name}' is over {MAX_FIELD_BYTES} bytes")
            return
        self.result.size += end - start
        if self.result.size > self.max_bytes:
            raise UploadError(413, f"the video is over the upload limit of {self.max_bytes // (1 << 20)} MB")
        chunk = data[start:end]
        self.hash.update(chunk)
        self.file.write(chunk)

    def _part_end(self):
        if self.name != self.file_field:
            self.result.fields[self.name] = self.value.decode("utf-8", "replace")

    def close(self):
        if self.file is not None:
            self.file.close()

    def discard(self):
        self.close()
        self.destination.unlink(missing_ok=True)
