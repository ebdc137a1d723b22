"""The channel-selective reader: a finished file read through its summary and chunk indexes.

`read_channels(path, want)` returns the same `Scan` as `mcapscan.scan_file(path, want)`,
message for message, for the wanted channels, doing less: it decompresses only the
chunks whose index lists a wanted channel, and inside a chunk it goes straight to
the wanted messages through the chunk's message indexes (no walk over the others).
Counts of every channel come from the summary's statistics.

It trusts nothing it cannot check. The fast path is taken only when the file is
finished, its summary is intact (its CRC), and the summary's records tile the data
section exactly (header, metadata records, every chunk with its message indexes,
DataEnd: nothing unindexed, nothing duplicated); every chunk it reads passes its
size and CRC check and every message the indexes point at is a message of that
channel. Anything else (an unfinished or damaged file, a file another writer made
without indexes) is read by the tolerant scanner, which names what it skips.
A damaged chunk holding none of the wanted channels is not read, so not named.
"""

from __future__ import annotations

import struct
import threading
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import zstandard

from recorder.mapfile import mapped
from recorder.mcapscan import (
    _BAD,
    MAGIC,
    MAX_CHUNK_BYTES,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    ChannelInfo,
    Scan,
    _Damaged,
    _decompress,
    _map,
    _Records,
    _str,
    scan_bytes,
)

OP_CHUNK_INDEX, OP_STATISTICS, OP_METADATA_INDEX = 0x08, 0x0B, 0x0D
_REC = struct.Struct("<BQ")
_CHUNK_INDEX = struct.Struct("<QQQQ")  # start and end time, chunk offset, chunk length
_STATS = struct.Struct("<QHIIIIQQ")
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_U16_U64 = struct.Struct("<HQ")
_MSG_INDEX = struct.Struct("<BQHI")  # opcode, length, channel id, entries' byte length
_LOCAL = threading.local()  # a zstd decompressor per thread (one is not thread-safe)
_BATCH_BYTES = 8 * 1024 * 1024  # decompressed chunk bytes gathered in one pass


@dataclass
class _Chunk:
    offset: int  # of the chunk record
    length: int  # of the chunk record, header included
    index_length: int  # of its message index records, after it
    index_offsets: dict[int, int]  # channel id -> offset of its message index record
    entries: dict[int, int] = field(default_factory=dict)  # channel id -> messages (checked)


@dataclass
class _Summary:
    chunks: list[_Chunk]
    metadata: list[tuple[int, int]]  # offset, length
    counts: dict[int, int] | None


def read_channels(path: str, want: Callable[[str], bool] = lambda _t: True) -> Scan:
    """The wanted channels of a trial file, through its indexes when they can be trusted;
    else through the tolerant scanner (`mcapscan.scan_file`), with its warnings."""
    with mapped(path) as view:
        scan = indexed(view, want)
        return scan if scan is not None else scan_bytes(view, want)


def indexed(buf: bytes | memoryview, want: Callable[[str], bool]) -> Scan | None:
    """The wanted channels through the indexes; None when they cannot be trusted."""
    mv = memoryview(buf)
    try:
        return _indexed(mv, want)
    except _BAD:
        return None


def _indexed(mv: memoryview, want: Callable[[str], bool]) -> Scan | None:
    n = len(mv)
    foot = n - len(MAGIC) - 29
    if foot < len(MAGIC) or bytes(mv[: len(MAGIC)]) != MAGIC or bytes(mv[-len(MAGIC) :]) != MAGIC:
        return None
    if _REC.unpack_from(mv, foot) != (OP_FOOTER, 20):
        return None
    start, _offsets, crc = struct.unpack_from("<QQI", mv, foot + 9)
    if not len(MAGIC) < start < foot or not crc or zlib.crc32(mv[start : foot + 25]) != crc:
        return None
    scan = Scan(finished=True)
    summary = _read_summary(mv, start, foot, scan)
    if summary is None or summary.counts is None:
        return None
    data_end = start - 13
    if not _tiles(mv, summary, data_end):
        return None
    scan.data_end_offset = data_end
    (dcrc,) = _U32.unpack_from(mv, data_end + 9)
    if dcrc and zlib.crc32(mv[:data_end]) != dcrc:
        return None
    for off, length in summary.metadata:
        if _REC.unpack_from(mv, off) != (OP_METADATA, length - 9):
            return None
        name, o = _str(mv[: off + length], off + 9)
        meta, o = _map(mv[: off + length], o)
        if o != off + length:
            return None
        scan.metadata[name] = meta
    keep = {cid for cid, ch in scan.channels.items() if want(ch.topic)}
    for cid in keep:
        scan.log[cid], scan.pub[cid], scan.data[cid] = [], [], []
    scan.counts = {cid: 0 for cid in scan.channels}
    for ch in summary.chunks:
        for cid, k in ch.entries.items():
            if cid not in scan.channels:
                return None
            scan.counts[cid] += k
    if not _read_chunks(mv, sorted(summary.chunks, key=lambda c: c.offset), keep, scan):
        return None
    nonzero = {k: v for k, v in summary.counts.items() if v}
    if {k: v for k, v in scan.counts.items() if v} != nonzero:
        return None
    return scan


def _read_summary(mv: memoryview, start: int, foot: int, scan: Scan) -> _Summary | None:
    rec = _Records(scan, lambda _t: False, None)
    chunks: list[_Chunk] = []
    metadata: list[tuple[int, int]] = []
    counts: dict[int, int] | None = None
    off = start
    while off + 9 <= foot:
        op, length = _REC.unpack_from(mv, off)
        body, nxt = off + 9, off + 9 + length
        if nxt > foot:
            return None
        r = mv[:nxt]
        if op in (3, 4):
            rec.ops[op](r, body, nxt)
        elif op == OP_CHUNK_INDEX:
            _st, _et, c_off, c_len = _CHUNK_INDEX.unpack_from(r, body)
            offsets = _u16_u64_map(r, body + 32)
            o = body + 36 + 10 * len(offsets)
            (mi_len,) = _U64.unpack_from(r, o)
            chunks.append(_Chunk(c_off, c_len, mi_len, offsets))
        elif op == OP_METADATA_INDEX:
            m_off, m_len = struct.unpack_from("<QQ", r, body)
            metadata.append((m_off, m_len))
        elif op == OP_STATISTICS:
            counts = _u16_u64_map(r, body + _STATS.size)
        off = nxt
    for c in scan.channels.values():
        c.schema_name = scan.schemas.get(c.schema_id, ("", "", b""))[0]
    return _Summary(chunks, metadata, counts) if off == foot else None


def _u16_u64_map(buf: memoryview, off: int) -> dict[int, int]:
    (n,) = _U32.unpack_from(buf, off)
    if n % 10 or off + 4 + n > len(buf):
        raise _Damaged("bad map")
    return dict(_U16_U64.iter_unpack(buf[off + 4 : off + 4 + n]))


def _tiles(mv: memoryview, s: _Summary, data_end: int) -> bool:
    """The summary accounts for every byte of the data section, once."""
    if _REC.unpack_from(mv, data_end) != (OP_DATA_END, 4):
        return False
    op, length = _REC.unpack_from(mv, len(MAGIC))
    if op != OP_HEADER:
        return False
    spans = [(o, o + n) for o, n in s.metadata]
    spans += [(c.offset, c.offset + c.length + c.index_length) for c in s.chunks]
    spans.sort()
    at = len(MAGIC) + 9 + length
    for lo, hi in spans:
        if lo != at:
            return False
        at = hi
    if at != data_end:
        return False
    for c in s.chunks:
        if _REC.unpack_from(mv, c.offset) != (OP_CHUNK, c.length - 9):
            return False
        idx_lo, idx_hi = c.offset + c.length, c.offset + c.length + c.index_length
        for cid, io in c.index_offsets.items():
            if not idx_lo <= io <= idx_hi - 15:
                return False
            op, ln, ch, n = _MSG_INDEX.unpack_from(mv, io)
            if op != OP_MESSAGE_INDEX or io + 9 + ln > idx_hi or ch != cid or n % 16 or 6 + n != ln:
                return False
            c.entries[cid] = n // 16
    return True


def _inflate(mv: memoryview, c: _Chunk) -> bytes | None:
    """One chunk's records, decompressed, size and CRC checked; None when they do not check."""
    rec = mv[: c.offset + c.length]
    body = c.offset + 9
    _st, _et, usize, crc = struct.unpack_from("<QQQI", rec, body)
    comp, o = _str(rec, body + 28)
    (n,) = _U64.unpack_from(rec, o)
    if o + 8 + n != len(rec) or usize > MAX_CHUNK_BYTES:
        return None
    if comp == "zstd":
        zd = getattr(_LOCAL, "zstd", None) or _new_zstd()
        inner = zd.decompress(rec[o + 8 :], max_output_size=max(usize, 1))
    else:
        inner = _decompress(comp, rec[o + 8 :], usize)
    if len(inner) != usize or (crc and zlib.crc32(inner) != crc):
        return None
    return inner


def _new_zstd() -> zstandard.ZstdDecompressor:
    zd = _LOCAL.zstd = zstandard.ZstdDecompressor()
    return zd


def _read_chunks(mv: memoryview, chunks: list[_Chunk], keep: set[int], scan: Scan) -> bool:
    """The wanted channels' messages of the chunks that hold them, in file order, gathered
    through the message indexes in one vectorised pass per batch of chunks (at most
    `_BATCH_BYTES` decompressed, plus one chunk, held at once); False when anything does
    not check."""
    batch: list[tuple[_Chunk, bytes]] = []
    held = 0
    for c in chunks:
        if not keep & c.index_offsets.keys():
            continue
        inner = _inflate(mv, c)
        if inner is None:
            return False
        batch.append((c, inner))
        held += len(inner)
        if held >= _BATCH_BYTES:
            if not _gather(mv, batch, keep, scan):
                return False
            batch, held = [], 0
    return _gather(mv, batch, keep, scan)


def _gather(mv: memoryview, batch: list[tuple[_Chunk, bytes]], keep: set[int], scan: Scan) -> bool:
    blobs: list[bytes] = []
    starts: list[int] = []  # per (chunk, wanted channel): file offset of its first index entry
    counts: list[int] = []
    cid_of: list[int] = []
    blob_of: list[int] = []
    for c, inner in batch:
        for cid in keep & c.index_offsets.keys():
            starts.append(c.index_offsets[cid] + 15)
            counts.append(c.entries[cid])
            cid_of.append(cid)
            blob_of.append(len(blobs))
        blobs.append(inner)
    total = sum(counts)
    if not total:
        return True
    sizes = np.array([len(b) for b in blobs], np.int64)
    data = blobs[0] if len(blobs) == 1 else b"".join(blobs)
    del batch[:], blobs[:]  # the chunks now live in `data` alone
    base = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    n = np.array(counts, np.int64)
    first = np.repeat(np.cumsum(n) - n, n)
    pos = np.repeat(np.array(starts, np.int64), n) + 16 * (np.arange(total) - first) + 8
    fbytes = np.frombuffer(mv, np.uint8)
    rel = fbytes[pos[:, None] + np.arange(8)].copy().view("<u8").ravel()
    blob = np.repeat(np.array(blob_of, np.int64), n)
    if (rel > (sizes[blob] - 31).clip(0)).any() or (sizes[blob] < 31).any():
        return False
    offs = rel.astype(np.int64) + base[blob]
    cids = np.repeat(np.array(cid_of, np.int64), n)
    order = np.argsort(offs, kind="stable")
    cids, blob, offs = cids[order], blob[order], offs[order]
    if total > 1 and np.diff(offs).min() < 31:
        return False
    head = np.frombuffer(data, np.uint8)[offs[:, None] + np.arange(31)]  # the message headers
    length = head[:, 1:9].copy().view("<u8").ravel()
    if (head[:, 0] != OP_MESSAGE).any() or (length < 22).any() or (length > len(data)).any():
        return False
    ends = offs + 9 + length.astype(np.int64)
    if (ends > (base + sizes)[blob]).any() or (total > 1 and (ends[:-1] > offs[1:]).any()):
        return False
    if (head[:, 9:11].copy().view("<u2").ravel() != cids).any():
        return False
    logs = head[:, 15:23].copy().view("<u8").ravel()
    pubs = head[:, 23:31].copy().view("<u8").ravel()
    for cid in keep:
        m = cids == cid
        if not m.any():
            continue
        scan.log[cid].extend(logs[m].tolist())
        scan.pub[cid].extend(pubs[m].tolist())
        lo, hi = (offs[m] + 31).tolist(), ends[m].tolist()
        scan.data[cid].extend([data[a:b] for a, b in zip(lo, hi, strict=True)])
    return True


__all__ = ["ChannelInfo", "Scan", "indexed", "read_channels"]
