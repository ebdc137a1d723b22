"""The trial file writer (docs/file-format.md): JSON channels with JSON Schemas, zstd chunks.

Chunks are closed when they would pass 1 MiB and at least every
`flush_interval_s`, and then handed to the OS, so a crash of the recorder loses
at most that interval. Channels are registered on first use, so a file holds
only the topics it has data for. Thread-safe: the camera path and the telemetry
path share one writer.

JSON is strict (`allow_nan=False`): `NaN` and `Infinity` are not JSON. A
non-finite number reaching the writer is a bug upstream (the decoder refuses
them); the recording must not die of it, so the value is written as `null`,
counted in `non_finite`, and a `NonFiniteWarning` is issued (an error under
the test suite's warnings-as-errors, so tests catch the bug loudly).
A header that cannot be written (a full disk at start) leaves no file behind.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import threading
import warnings
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from recorder import contract
from recorder.errors import WriteError

CHUNK_LIMIT = 1024 * 1024
_RECORD_OVERHEAD = 64  # message record header and index entry, generous


def _software() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"twip {version('twip')}"
    except PackageNotFoundError:
        return "twip (source tree)"


SOFTWARE = _software()


class NonFiniteWarning(RuntimeWarning):
    """A NaN or infinity reached the trial writer; it was written as null."""


def _finite(v: Any) -> Any:
    """`v` with every non-finite float replaced by None (for strict JSON)."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(x) for x in v]
    return v


class TrialWriter:
    def __init__(
        self,
        path: str | Path,
        flush_interval_s: float = 0.5,
        stream: IO[bytes] | None = None,
        library: str = SOFTWARE,
    ) -> None:
        self.path = Path(path)
        self._own = stream is None
        self._final_size: int | None = None
        try:
            self._stream: IO[bytes] = stream if stream is not None else open(self.path, "xb")
        except OSError as e:
            raise WriteError(f"cannot create {self.path}: {e.strerror or e}") from e
        self._writer = Writer(
            self._stream, chunk_size=CHUNK_LIMIT, compression=CompressionType.ZSTD
        )
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._chunk_bytes = 0
        self._flush_ns = int(flush_interval_s * 1e9)
        self._last_flush_ns: int | None = None
        self.messages = 0
        self.non_finite = 0  # messages that had a NaN or infinity, written with null
        self.closed = False
        try:  # the header reaches the disk now: a full disk at start leaves no file
            self._guard(lambda: self._writer.start(profile="", library=library))
            self._guard(self._stream.flush)
        except WriteError:
            self.abandon()
            raise

    def _guard(self, fn: Any) -> Any:
        try:
            return fn()
        except OSError as e:
            raise WriteError(f"cannot write {self.path}: {e.strerror or e}") from e

    # ------------------------------------------------------------------ channels
    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        t = contract.JSON_TOPICS[topic]
        sid = self._writer.register_schema(
            t.schema_name, contract.JSON_SCHEMA_ENCODING, t.schema_bytes
        )
        self._schemas[t.schema_name] = sid
        cid = self._writer.register_channel(topic, contract.JSON_ENCODING, sid)
        self._channels[topic] = cid
        self._chunk_bytes += len(t.schema_bytes) + 2 * _RECORD_OVERHEAD
        return cid

    def register_raw_channel(
        self,
        topic: str,
        schema_name: str,
        schema_encoding: str,
        schema: bytes,
        encoding: str,
        metadata: dict[str, str] | None = None,
    ) -> None:
        """A channel with the schema given (the protobuf camera images; a recovered file's
        channels). An empty `schema_name` registers the channel without a schema."""
        with self._lock:
            if topic in self._channels:
                return
            sid = 0
            if schema_name:
                sid = self._writer.register_schema(schema_name, schema_encoding, schema)
            self._channels[topic] = self._writer.register_channel(
                topic, encoding, sid, metadata or {}
            )
            self._chunk_bytes += len(schema) + len(str(metadata or "")) + 2 * _RECORD_OVERHEAD

    # ------------------------------------------------------------------ writing
    def write(
        self, topic: str, message: dict[str, Any], log_time_ns: int, publish_time_ns: int
    ) -> None:
        try:
            data = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
        except ValueError:  # NaN or infinity: a bug upstream, but never a lost recording
            data = json.dumps(_finite(message), separators=(",", ":"), allow_nan=False).encode()
            with self._lock:
                self.non_finite += 1
            warnings.warn(
                f"{self.path}: a non-finite number in a {topic} message, written as null",
                NonFiniteWarning,
                stacklevel=2,
            )
        self.write_bytes(topic, data, log_time_ns, publish_time_ns)

    def write_bytes(
        self,
        topic: str,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int,
        sequence: int | None = None,
    ) -> None:
        """Write one message; `sequence` defaults to the writer's message count."""
        with self._lock:
            if self.closed:
                raise WriteError(f"{self.path} is already closed")
            cid = self._channel(topic) if topic in contract.JSON_TOPICS else self._channels[topic]
            size = len(data) + _RECORD_OVERHEAD
            if self._chunk_bytes and self._chunk_bytes + size > CHUNK_LIMIT:
                self._flush_locked()
            self._chunk_bytes += size
            self._guard(
                lambda: self._writer.add_message(
                    cid,
                    log_time_ns,
                    data,
                    publish_time_ns,
                    sequence=(self.messages if sequence is None else sequence) & 0xFFFFFFFF,
                )
            )
            self.messages += 1

    def metadata(self, name: str, data: dict[str, str]) -> None:
        with self._lock:
            self._guard(
                lambda: self._writer.add_metadata(name, {k: str(v) for k, v in data.items()})
            )

    def maybe_flush(self, now_ns: int) -> None:
        """Close the current chunk if the flush interval has passed."""
        if self._last_flush_ns is None:
            self._last_flush_ns = now_ns
        elif now_ns - self._last_flush_ns >= self._flush_ns:
            with self._lock:
                self._flush_locked()
            self._last_flush_ns = now_ns

    def _flush_locked(self) -> None:
        self._guard(self._writer.flush)
        self._chunk_bytes = 0
        if self._own:
            self._check_still_there()

    def _check_still_there(self) -> None:
        """Writes to a deleted file succeed and go nowhere: notice, and say so."""
        try:
            same = os.stat(self.path).st_ino == os.fstat(self._stream.fileno()).st_ino
        except OSError:
            same = False
        if not same:
            raise WriteError(f"{self.path} was removed or replaced while recording")

    def size_bytes(self) -> int:
        """Bytes written so far; after `close()`, the finished file's size."""
        if self._final_size is not None:
            return self._final_size
        try:
            return self._stream.tell()
        except (OSError, ValueError):
            return 0

    def close(self) -> None:
        """Finish the file: summary, indexes, footer. Safe to call twice."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            try:
                self._guard(self._writer.finish)
                self._guard(self._stream.flush)
                with contextlib.suppress(OSError, ValueError):
                    self._final_size = self._stream.tell()
                if self._own:
                    self._guard(lambda: os.fsync(self._stream.fileno()))
            finally:
                if self._own:
                    with contextlib.suppress(OSError):
                        self._stream.close()

    def abandon(self) -> None:
        """Close the stream without finishing (after a write error). A file of ours that
        holds nothing on disk (its header never got there) is removed."""
        with self._lock:
            self.closed = True
            if not self._own:
                return
            empty = False
            with contextlib.suppress(OSError, ValueError):
                st = os.fstat(self._stream.fileno())
                same = os.stat(self.path).st_ino == st.st_ino
                empty = same and st.st_size == 0
            with contextlib.suppress(OSError, ValueError):
                self._stream.close()
            if empty:
                with contextlib.suppress(OSError):
                    self.path.unlink()
