"""What a trial file says about itself cheaply: finished or not, and its `trial` metadata.

For a dashboard listing a folder before any analysis: a few small reads per
file, never a decompression. A finished file (footer and closing magic) is read
through its summary: the footer names the summary, the summary's offsets name
the metadata index, the index names the `trial` Metadata record, which is read
alone. A file without a usable summary (still being recorded, killed, or written
without one) is read from its start instead, a bounded walk over the first
records (`START_SCAN_BYTES`): the recorder writes its metadata right after the
header. Nothing here raises for what a file holds: garbage gives `trial=None`.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_METADATA, OP_METADATA_INDEX = 0x01, 0x02, 0x0C, 0x0D
OP_SUMMARY_OFFSET = 0x0E
FOOTER_BYTES = 1 + 8 + 20 + len(MAGIC)  # opcode, length, summary start/offset start, crc; magic
START_SCAN_BYTES = 256 * 1024  # how far into an unfinished file its metadata is looked for
MAX_RECORD_BYTES = 1 << 20  # a metadata record or index larger than this is not believed
_REC = struct.Struct("<BQ")
_U32, _U64 = struct.Struct("<I"), struct.Struct("<Q")
_FOOTER = struct.Struct("<BQQQI")
_SUMMARY_OFFSET = struct.Struct("<BQQ")


@dataclass(frozen=True)
class QuickInfo:
    finished: bool  # the footer and closing magic are there
    trial: dict[str, str] | None  # the `trial` metadata record, if one could be read


class _Bad(Exception):
    """Bytes that cannot be what they claim."""


def _string(buf: bytes, off: int) -> tuple[str, int]:
    if off + 4 > len(buf):
        raise _Bad
    (n,) = _U32.unpack_from(buf, off)
    end = off + 4 + n
    if end > len(buf):
        raise _Bad
    try:
        return buf[off + 4 : end].decode("utf-8"), end
    except UnicodeDecodeError:
        raise _Bad from None


def metadata_record(body: bytes) -> tuple[str, dict[str, str]]:
    """A Metadata record's body: its name and its key-value map."""
    name, off = _string(body, 0)
    if off + 4 > len(body):
        raise _Bad
    (n,) = _U32.unpack_from(body, off)
    off += 4
    end = off + n
    if end > len(body):
        raise _Bad
    out: dict[str, str] = {}
    while off < end:
        k, off = _string(body, off)
        v, off = _string(body, off)
        out[k] = v
    if off != end:
        raise _Bad
    return name, out


def _read(fd: int, off: int, n: int) -> bytes:
    data = os.pread(fd, n, off)
    if len(data) != n:
        raise _Bad
    return data


def _record_at(fd: int, off: int, op: int, size: int) -> bytes:
    """The body of the record of opcode `op` at `off`."""
    head = _read(fd, off, _REC.size)
    got, n = _REC.unpack(head)
    if got != op or n > MAX_RECORD_BYTES or off + _REC.size + n > size:
        raise _Bad
    return _read(fd, off + _REC.size, n)


def _trial_from_summary(fd: int, size: int) -> dict[str, str] | None:
    """The `trial` record through a finished file's summary; _Bad if the summary is unusable."""
    op, n, summary_start, offsets_start, _crc = _FOOTER.unpack(
        _read(fd, size - FOOTER_BYTES, _FOOTER.size)
    )
    foot = size - FOOTER_BYTES
    if op != OP_FOOTER or n != 20 or not len(MAGIC) < summary_start < foot:
        raise _Bad
    # where the metadata index records are: from the summary offsets, or the whole summary
    has_offsets = summary_start <= offsets_start < foot
    lo, hi = summary_start, offsets_start if has_offsets else foot
    if has_offsets:
        offs = _read(fd, offsets_start, foot - offsets_start)
        at = 0
        while at + _REC.size + _SUMMARY_OFFSET.size <= len(offs):
            rop, rn = _REC.unpack_from(offs, at)
            if rop != OP_SUMMARY_OFFSET:
                break
            group, start, length = _SUMMARY_OFFSET.unpack_from(offs, at + _REC.size)
            if group == OP_METADATA_INDEX:
                if not summary_start <= start <= start + length <= foot:
                    raise _Bad
                lo, hi = start, start + length
                break
            at += _REC.size + rn
        else:
            return None  # no metadata index: the file has no metadata
    if hi - lo > MAX_RECORD_BYTES:
        raise _Bad
    buf = _read(fd, lo, hi - lo)
    at = 0
    while at + _REC.size <= len(buf):
        rop, rn = _REC.unpack_from(buf, at)
        body = at + _REC.size
        if body + rn > len(buf):
            raise _Bad
        if rop == OP_METADATA_INDEX and rn >= 16:
            moff, mlen = struct.unpack_from("<QQ", buf, body)
            name, _ = _string(buf[: body + rn], body + 16)
            if name == "trial":
                record = _record_at(fd, moff, OP_METADATA, size)
                got, meta = metadata_record(record)
                if got != "trial" or mlen != _REC.size + len(record):
                    raise _Bad
                return meta
        at = body + rn
    return None


def _trial_from_start(fd: int, size: int) -> dict[str, str] | None:
    """The first `trial` record among the file's first records (bounded), or None."""
    buf = os.pread(fd, min(size, START_SCAN_BYTES), 0)
    if not buf.startswith(MAGIC):
        return None
    at = len(MAGIC)
    while at + _REC.size <= len(buf):
        op, n = _REC.unpack_from(buf, at)
        body = at + _REC.size
        if op == OP_METADATA:
            if body + n > len(buf):
                return None  # torn, or beyond the bound
            try:
                name, meta = metadata_record(buf[body : body + n])
            except _Bad:
                return None
            if name == "trial":
                return meta
        elif op == OP_FOOTER or op == 0 or n > size:
            return None
        at = body + n
    return None


def quick_info(path: str | os.PathLike[str]) -> QuickInfo:
    """Whether the file is finished, and its `trial` metadata; OSError if it cannot be opened."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    try:
        size = os.fstat(fd).st_size
        finished = False
        if size >= len(MAGIC) + FOOTER_BYTES:
            tail = os.pread(fd, FOOTER_BYTES, size - FOOTER_BYTES)
            finished = tail.endswith(MAGIC) and _REC.unpack_from(tail) == (OP_FOOTER, 20)
        if finished:
            try:
                trial = _trial_from_summary(fd, size)
                if trial is not None:
                    return QuickInfo(True, trial)
            except (_Bad, struct.error, OSError, ValueError):
                pass  # a damaged summary, or one without a metadata index: look at the start
        try:
            return QuickInfo(finished, _trial_from_start(fd, size))
        except (struct.error, OSError, ValueError):
            return QuickInfo(finished, None)
    finally:
        os.close(fd)


OP_MESSAGE, OP_CHUNK = 0x05, 0x06
_TIMES = struct.Struct("<QQ")  # a chunk's message_start_time, message_end_time
_MSG_TIME = struct.Struct("<HIQ")  # a message's channel_id, sequence, log_time


@dataclass(frozen=True)
class Progress:
    """How far a file's records reach: for telling a recording that grows from one left behind."""

    magic: bool  # the file starts with the MCAP magic
    newest_ns: int | None  # the newest log_time of the whole chunks and messages walked
    offset: int  # where the walk stopped (the first record not whole yet)


def progress(path: str | os.PathLike[str], since: Progress | None = None) -> Progress:
    """Walk the file's records from `since` (an earlier walk of the same file) on.

    Reads the 9-byte record headers, plus 16 bytes of each chunk (its message
    times) or message (its log_time): never a decompression. OSError if the
    file cannot be opened; garbage gives `magic=False`.
    """
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    try:
        size = os.fstat(fd).st_size
        if since is None or not since.magic or since.offset > size:
            if os.pread(fd, len(MAGIC), 0) != MAGIC:
                return Progress(False, None, 0)
            since = Progress(True, None, len(MAGIC))
        at, newest = since.offset, since.newest_ns
        while at + _REC.size <= size:
            op, n = _REC.unpack(os.pread(fd, _REC.size, at))
            end = at + _REC.size + n
            if end > size or op == OP_FOOTER or op == 0:
                break  # not whole yet, or the end
            t: int | None = None
            if op == OP_CHUNK and n >= _TIMES.size:
                t = _TIMES.unpack(os.pread(fd, _TIMES.size, at + _REC.size))[1]
            elif op == OP_MESSAGE and n >= _MSG_TIME.size:
                t = _MSG_TIME.unpack(os.pread(fd, _MSG_TIME.size, at + _REC.size))[2]
            if t is not None and (newest is None or t > newest):
                newest = t
            at = end
        return Progress(True, newest, at)
    except struct.error:
        return Progress(True, since.newest_ns if since else None, since.offset if since else 0)
    finally:
        os.close(fd)
