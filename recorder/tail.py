"""Follow a trial file while it is being written: only what is new, parsed once.

`McapTail` keeps the byte offset of the first record it has not parsed yet.
Each `poll()` reads what the file gained since (at most `max_bytes`), parses
the records that are complete and keeps the cut-off rest for the next poll,
so a chunk the writer is halfway through writing is read when it is whole.
The records are checked as the tolerant reader checks them (recorder/mcapscan.py:
a chunk that fails to decompress, its size or its CRC is skipped and named,
a duplicated chunk counts once); a damaged record is skipped to the next
plausible record. `finished` is set when the footer and the closing magic are
there: the recording is over and the file complete.

It works for any writer of the folder: it reads the file, never talks to the
recorder. The recorder's writer closes a chunk at least every 0.5 s
(recorder/writer.py), so what a tail sees is at most that old, plus its own
polling interval.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Callable
from dataclasses import dataclass

from recorder.errors import ScanError
from recorder.mapfile import regular
from recorder.mcapscan import (
    _BAD,
    _DATA_OPS,
    _REC,
    MAGIC,
    MAX_CHUNK_BYTES,
    OP_DATA_END,
    OP_FOOTER,
    OP_MESSAGE_INDEX,
    ChannelInfo,
    Scan,
    _Records,
    _resync,
)

# A record longer than this cannot be one the writers make: a chunk is at most
# MAX_CHUNK_BYTES (compressed no larger than that plus zstd's margin); a bogus
# length must not make the tail wait for gigabytes that never come.
MAX_RECORD_BYTES = MAX_CHUNK_BYTES + (1 << 20)
_SUMMARY_OPS = frozenset((0x03, 0x04, 0x08, 0x0A, 0x0B, 0x0D, 0x0E))
_AT_BYTE = re.compile(r"at byte (\d+)")


@dataclass(frozen=True, slots=True)
class TailMessage:
    """One message of a wanted channel: its channel, topic, times (ns) and raw bytes."""

    channel_id: int
    topic: str
    log_time: int
    publish_time: int
    data: bytes


class McapTail:
    """The new messages of a growing MCAP file, poll by poll.

    `want(topic)` chooses the channels whose messages `poll()` returns; the
    channels, schemas and metadata of every channel are kept in `scan`.
    """

    def __init__(self, path: str | os.PathLike[str], want: Callable[[str], bool] = lambda _t: True):
        self.path = os.fspath(path)
        regular(os.stat(self.path), self.path)
        self._fd = os.open(self.path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
        try:
            regular(os.fstat(self._fd), self.path)
        except ScanError:
            os.close(self._fd)
            raise
        self.scan = Scan()
        self._out: list[TailMessage] = []
        self._records = _Records(self.scan, want, self._sink)
        self._buf = b""  # bytes read and not parsed yet; they start at `offset`
        self.offset = 0  # file offset of the first byte not parsed
        self._magic = False
        self._summary = False  # past DataEnd: only the summary and the footer follow
        self.finished = False
        self.closed = False

    # ------------------------------------------------------------------ state
    @property
    def channels(self) -> dict[int, ChannelInfo]:
        return self.scan.channels

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        return self.scan.metadata

    @property
    def warnings(self) -> list[str]:
        return self.scan.warnings

    @property
    def read_bytes(self) -> int:
        """How far into the file this tail has read (parsed or waiting to be)."""
        return self.offset + len(self._buf)

    def size(self) -> int:
        """The file's size now."""
        return os.fstat(self._fd).st_size

    def _sink(self, cid: int, _seq: int, log: int, pub: int, data: memoryview) -> None:
        self._out.append(TailMessage(cid, self.scan.channels[cid].topic, log, pub, bytes(data)))

    # ------------------------------------------------------------------ reading
    def poll(self, max_bytes: int = 16 << 20) -> list[TailMessage]:
        """The wanted messages of the records completed since the last poll.

        Reads at most `max_bytes` new bytes (call again while `behind()`), so a
        first poll of a long file does not hold it all at once.
        """
        if self.closed or self.finished:
            return []
        size = self.size()
        if size < self.read_bytes:
            raise ScanError(f"the file shrank to {size} bytes while being followed", self.path)
        want = min(size - self.read_bytes, max_bytes)
        if want > 0:
            new = os.pread(self._fd, want, self.read_bytes)
            self._buf += new
        if not self._magic:
            if len(self._buf) < len(MAGIC):
                return []
            if self._buf[: len(MAGIC)] != MAGIC:
                raise ScanError("not an MCAP file (bad magic)", self.path)
            self._magic = True
            self._consume(len(MAGIC))
        self._parse()
        out, self._out = self._out, []
        return out

    def behind(self) -> bool:
        """Whether the file holds bytes this tail has not read yet."""
        return not self.finished and not self.closed and self.size() > self.read_bytes

    def _consume(self, n: int) -> None:
        self._buf = self._buf[n:]
        self.offset += n

    def _parse(self) -> None:
        mv = memoryview(self._buf)
        off, end = 0, len(mv)
        try:
            while off + 9 <= end and not self.finished:
                op, length = _REC.unpack_from(mv, off)
                body, nxt = off + 9, off + 9 + length
                plausible = length <= MAX_RECORD_BYTES and (
                    op in _DATA_OPS or op == OP_FOOTER or (self._summary and op in _SUMMARY_OPS)
                )
                if plausible and nxt + (len(MAGIC) if op == OP_FOOTER else 0) > end:
                    break  # not all there yet: the next poll reads the rest
                if plausible and self._record(mv, op, off, body, nxt):
                    off = nxt + (len(MAGIC) if op == OP_FOOTER else 0)
                    continue
                self._records.open_damage(self.offset + off, "damaged data")
                again = _resync(mv, off + 1, end)
                if again is None:  # keep a record header's worth: it may be the next one
                    off = max(off + 1, end - 8)
                    break
                off = again
        finally:
            mv.release()
        self._consume(off)

    def _record(self, mv: memoryview, op: int, off: int, body: int, nxt: int) -> bool:
        """Handle one complete record; False if it is damaged."""
        if op == OP_FOOTER:
            if nxt - body != 20:
                return False
            self.finished = True
            if bytes(mv[nxt : nxt + len(MAGIC)]) != MAGIC:
                self.scan.warnings.append(f"footer at byte {self.offset + off} without the magic")
            self.scan.finished = True
            return True
        if self._summary:  # summary records repeat what the data section said
            return True
        if op != OP_MESSAGE_INDEX:
            self._records.close_damage(self.offset + off)
        n_warn, damage = len(self.scan.warnings), self._records.damage
        n_seen = len(self._records.seen_chunks)
        try:
            self._records.record(mv, op, off, body, nxt)
        except _BAD:
            return False
        finally:
            self._to_file_offsets(n_warn, damage, n_seen)
        if op == OP_DATA_END:
            self._summary = True
            self.scan.data_end_offset = self.offset + off
        return True

    def _to_file_offsets(self, n_warn: int, damage: object, n_seen: int) -> None:
        """mcapscan's handlers name offsets in the buffer they are given, which starts at
        `self.offset` of the file: name file offsets instead."""
        base = self.offset
        if not base:
            return
        for i in range(n_warn, len(self.scan.warnings)):
            w = self.scan.warnings[i]
            self.scan.warnings[i] = _AT_BYTE.sub(lambda m: f"at byte {int(m[1]) + base}", w, 1)
        d = self._records.damage
        if d is not None and d is not damage:
            d.off += base
        seen = self._records.seen_chunks
        if len(seen) > n_seen:  # the chunk just read: remembered at its file offset
            key = next(reversed(seen))
            seen[key] += base

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            with contextlib.suppress(OSError):
                os.close(self._fd)

    def __enter__(self) -> McapTail:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
