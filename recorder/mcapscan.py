"""A lean, tolerant reader of MCAP records for analysis (docs/file-format.md).

Keeps (log_time, publish_time, data) of the channels asked for, trusting nothing
unchecked: *finished* means the footer and closing magic are there; a chunk that
fails to decompress, its size or its CRC is skipped and named (`damaged chunk at
byte N: M messages lost`) and the walk resynchronises; a chunk over
`MAX_CHUNK_BYTES` is refused (decompression is capped); a duplicated chunk counts
once. A torn last chunk (a killed recorder) gives up its complete messages.
"""

from __future__ import annotations

import contextlib
import re
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field

import zstandard

from recorder.errors import ScanError
from recorder.mapfile import mapped

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_METADATA, OP_DATA_END = 0x07, 0x0C, 0x0F
# what a data section may hold; where a resynchronisation may land (length < 4 GiB)
_DATA_OPS = frozenset((0x01, 0x03, 0x04, 0x05, 0x06, 0x07, 0x09, 0x0C, 0x0F))
# The largest chunk any reader decompresses (the writers' chunks are <= 1 MiB).
MAX_CHUNK_BYTES = 64 * 1024 * 1024

_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_REC, _MSG, _CHUNK = struct.Struct("<BQ"), struct.Struct("<HIQQ"), struct.Struct("<QQQI")
_RESYNC = re.compile(rb"[\x02\x06\x07\x0c\x0f].{4}\x00\x00\x00\x00", re.DOTALL)


@dataclass
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    schema_name: str = ""
    schema_id: int = 0
    metadata: dict[str, str] = field(default_factory=dict)


@dataclass
class Scan:
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)  # name, enc, data
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    log: dict[int, list[int]] = field(default_factory=dict)  # per channel, parallel lists
    pub: dict[int, list[int]] = field(default_factory=dict)
    data: dict[int, list[bytes]] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    finished: bool = False  # the footer and closing magic are there
    torn: str | None = None  # why the scan stopped early, if it did
    salvaged_from_torn_chunk: int = 0
    data_end_offset: int | None = None  # offset of the DataEnd record, when read
    warnings: list[str] = field(default_factory=list)  # damaged, refused, duplicated data
    damaged_chunks: int = 0  # skipped: damaged or refused
    duplicate_chunks: int = 0


Sink = Callable[[int, int, int, memoryview], None]  # channel id, log, publish, data
SeqSink = Callable[[int, int, int, int, memoryview], None]  # channel id, sequence, log, pub, data


class _Damaged(Exception):
    """A record whose bytes cannot be right: skip it, resynchronise."""


_BAD = (_Damaged, struct.error, ValueError, zstandard.ZstdError)


@dataclass
class _Damage:
    off: int
    what: str  # "damaged chunk", "damaged data", "chunk refused (...)"
    lost: int | None = None  # messages, from the indexes after a skipped chunk; None: unknown


def _str(buf: bytes | memoryview, off: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    if off + n > len(buf):
        raise _Damaged(f"string of {n} bytes runs past the record")
    return bytes(buf[off : off + n]).decode(), off + n


def _map(buf: bytes | memoryview, off: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    end = off + n
    if end > len(buf):
        raise _Damaged(f"map of {n} bytes runs past the record")
    out = {}
    while off < end:
        k, off = _str(buf, off)
        v, off = _str(buf, off)
        out[k] = v
    return out, end


class _Records:
    """Handles the records found at top level or inside chunks."""

    def __init__(self, scan: Scan, want: Callable[[str], bool], sink: SeqSink | None) -> None:
        self.scan, self.want, self.sink = scan, want, sink
        self.keep: set[int] = set()
        self.ops = {3: self.schema, 4: self.channel, 5: self.message, 7: self.message_index}
        self.ops[OP_METADATA] = self.metadata
        self.seen_chunks: dict[tuple[int, int, int, int, int, int], int] = {}
        self.damage: _Damage | None = None  # the damage being skipped, until good data resumes

    def open_damage(self, off: int, what: str) -> None:
        if self.damage is None:
            self.damage = _Damage(off, what)
            self.scan.damaged_chunks += what != "damaged data"

    def close_damage(self, at: int) -> None:
        d, self.damage = self.damage, None
        if d is None:
            return
        n = "an unknown number of" if d.lost is None else d.lost
        skipped = f" ({at - d.off} bytes skipped)" if d.what == "damaged data" else ""
        self.scan.warnings.append(f"{d.what} at byte {d.off}{skipped}: {n} messages lost")

    def message_index(self, buf: memoryview, body: int, nxt: int) -> None:
        (n,) = _U32.unpack_from(buf, body + 2)
        if body + 6 + n != nxt or n % 16:
            raise _Damaged("bad message index")
        if self.damage is not None:  # the index of the chunk just skipped: count its messages
            self.damage.lost = (self.damage.lost or 0) + n // 16

    def schema(self, buf: memoryview, off: int, nxt: int) -> None:
        (sid,) = _U16.unpack_from(buf, off)
        name, o = _str(buf, off + 2)
        enc, o = _str(buf, o)
        (n,) = _U32.unpack_from(buf, o)
        if o + 4 + n != nxt:
            raise _Damaged("bad schema record")
        self.scan.schemas[sid] = (name, enc, bytes(buf[o + 4 : o + 4 + n]))

    def channel(self, buf: memoryview, off: int, nxt: int) -> None:
        cid, sid = struct.unpack_from("<HH", buf, off)
        topic, o = _str(buf, off + 4)
        enc, o = _str(buf, o)
        meta, o = _map(buf, o)
        if o != nxt:
            raise _Damaged("bad channel record")
        sname = self.scan.schemas.get(sid, ("", "", b""))[0]
        self.scan.channels[cid] = ChannelInfo(cid, topic, enc, sname, sid, meta)
        self.scan.counts.setdefault(cid, 0)
        if self.want(topic):
            self.keep.add(cid)
            for d in (self.scan.log, self.scan.pub, self.scan.data):
                d.setdefault(cid, [])

    def message(self, buf: memoryview, body: int, nxt: int) -> None:
        if nxt - body < 22:
            raise _Damaged(f"message record of {nxt - body} bytes")
        (cid, seq, lt, pt), scan = _MSG.unpack_from(buf, body), self.scan
        scan.counts[cid] = scan.counts.get(cid, 0) + 1
        if cid in self.keep and self.sink is not None:
            self.sink(cid, seq, lt, pt, buf[body + 22 : nxt])
        elif cid in self.keep:
            scan.log[cid].append(lt)
            scan.pub[cid].append(pt)
            scan.data[cid].append(bytes(buf[body + 22 : nxt]))

    def inner(self, buf: memoryview, partial: bool = False) -> None:
        """The records of a decompressed chunk (`partial`: its last record may be cut)."""
        off, end = 0, len(buf)
        while off + 9 <= end:
            op, length = _REC.unpack_from(buf, off)
            body, nxt = off + 9, off + 9 + length
            if partial and nxt > end:
                return
            if nxt > end or op not in (OP_MESSAGE, OP_SCHEMA, OP_CHANNEL):
                raise _Damaged(f"bad record (opcode {op:#x}) at byte {off} of the chunk")
            self.ops[op](buf[:nxt], body, nxt)
            off = nxt

    def chunk(self, buf: memoryview, off: int, body: int, nxt: int, partial: bool = False) -> None:
        """A chunk (`partial`: torn, its bytes stop at `nxt`: keep its complete messages)."""
        rec = buf[:nxt]
        st, et, usize, crc = _CHUNK.unpack_from(rec, body)
        comp, o = _str(rec, body + 28)
        (n,) = _U64.unpack_from(rec, o)
        too_big = f"it declares {usize} bytes uncompressed, over the 64 MiB limit"
        if partial:
            if usize > MAX_CHUNK_BYTES:
                return self.scan.warnings.append(f"torn chunk at byte {off} refused: {too_big}")
            return self.inner(memoryview(_decompress(comp, rec[o + 8 :], usize, True)), True)
        if o + 8 + n != nxt:
            raise _Damaged("its lengths disagree")
        if usize > MAX_CHUNK_BYTES:
            self.close_damage(off)
            return self.open_damage(off, f"refused chunk ({too_big})")
        data = rec[o + 8 : nxt]
        key = (st, et, usize, crc, n, zlib.crc32(data))
        first = self.seen_chunks.setdefault(key, off)
        if first != off:
            self.scan.duplicate_chunks += 1
            dup = f"duplicated chunk at byte {off} (the same as the chunk at byte {first})"
            return self.scan.warnings.append(dup + ": counted once")
        inner = _decompress(comp, data, usize)
        if len(inner) != usize or (crc and zlib.crc32(inner) != crc):
            raise _Damaged("wrong size or CRC")
        self.inner(memoryview(inner))

    def top(self, buf: memoryview, off: int, end: int) -> None:
        """Walk the data section in buf[off:end], skipping and naming damaged records."""
        scan = self.scan
        while off + 9 <= end:
            op, length = _REC.unpack_from(buf, off)
            body, nxt = off + 9, off + 9 + length
            if op in _DATA_OPS and nxt <= end:
                with contextlib.suppress(*_BAD):
                    if op != OP_MESSAGE_INDEX:
                        self.close_damage(off)
                    self.record(buf, op, off, body, nxt)
                    if op == OP_DATA_END:
                        break
                    off = nxt
                    continue
            # damaged (or cut off): find the next record that is plausibly real
            again = _resync(buf, off + 1, end)
            if again is None and nxt > end and not scan.finished:
                self.close_damage(off)
                scan.torn = f"record at byte {off} cut off ({end - body} of {length} bytes)"
                if op == OP_CHUNK:
                    scan.salvaged_from_torn_chunk = self.torn_chunk(buf, body, end)
                return
            self.open_damage(off, "damaged chunk" if op == OP_CHUNK else "damaged data")
            if again is None:
                off = end
                break
            off = again
        if off < end and not scan.finished and scan.data_end_offset is None:
            scan.torn = f"file ends inside a record header at byte {off}"
        self.close_damage(off)

    def record(self, buf: memoryview, op: int, off: int, body: int, nxt: int) -> None:
        if op == OP_CHUNK:
            self.chunk(buf, off, body, nxt)
        elif op in self.ops:
            self.ops[op](buf[:nxt], body, nxt)
        elif op == OP_DATA_END:
            self.scan.data_end_offset = off
            (crc,) = _U32.unpack_from(buf, body)
            if crc and not self.scan.warnings and zlib.crc32(buf[:off]) != crc:
                self.scan.warnings.append(f"data section CRC mismatch (checked at byte {off})")

    def metadata(self, buf: memoryview, body: int, nxt: int) -> None:
        name, o = _str(buf, body)
        meta, o = _map(buf, o)
        if o != nxt:
            raise _Damaged("bad metadata record")
        self.scan.metadata[name] = meta

    def torn_chunk(self, buf: memoryview, body: int, end: int) -> int:
        """Salvage the complete messages of a chunk whose bytes stop early."""
        before = sum(self.scan.counts.values())
        with contextlib.suppress(*_BAD):
            self.chunk(buf, body - 9, body, end, partial=True)
        return sum(self.scan.counts.values()) - before


def _resync(buf: memoryview, start: int, end: int) -> int | None:
    """The offset of the next record that is plausibly real, searching from `start`."""
    for m in _RESYNC.finditer(buf, start, end):
        op, length = _REC.unpack_from(buf, p := m.start())
        body, nxt = p + 9, p + 9 + length
        rec = buf[: min(nxt, end)]
        with contextlib.suppress(*_BAD):
            if op == OP_CHUNK:
                comp, o = _str(rec, body + 28)
                ok = comp in ("", "zstd", "lz4") and o + 8 + _U64.unpack_from(rec, o)[0] == nxt
            elif op == OP_MESSAGE_INDEX:
                ok = length == 6 + _U32.unpack_from(rec, body + 2)[0] and (length - 6) % 16 == 0
            elif op == OP_METADATA:
                ok = _map(rec, _str(rec, body)[1])[1] == nxt
            else:  # DataEnd, Footer: fixed lengths
                ok = (op, length) in ((OP_DATA_END, 4), (OP_FOOTER, 20))
            if ok and nxt <= end:
                return p
    return None


def _decompress(comp: str, data: memoryview, usize: int, partial: bool = False) -> bytes:
    """At most min(usize, MAX_CHUNK_BYTES) bytes (plus one, to notice more), streamed."""
    cap = min(usize, MAX_CHUNK_BYTES) + 1
    if comp == "":
        return bytes(data[:cap])
    if comp == "zstd":
        reader = zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=False)
        try:
            return bytes(reader.read(cap))
        except zstandard.ZstdError:
            if not partial:
                raise
            return b""
    if comp == "lz4":
        import lz4.frame

        try:
            return bytes(lz4.frame.LZ4FrameDecompressor().decompress(bytes(data), max_length=cap))
        except RuntimeError as e:
            if partial:
                return b""
            raise _Damaged(f"lz4: {e}") from None
    raise _Damaged(f"unsupported chunk compression {comp!r}")


def _summary(rec: _Records, mv: memoryview, foot: int) -> int:
    """Read a finished file's summary (schemas, channels); returns where its data section ends."""
    start: int
    start, _offsets, crc = struct.unpack_from("<QQI", mv, foot + 9)
    if not len(MAGIC) < start < foot:
        return foot
    off = start
    with contextlib.suppress(*_BAD):
        if crc and zlib.crc32(mv[start : foot + 25]) != crc:
            raise _Damaged("summary CRC mismatch")
        while off + 9 <= foot:
            op, length = _REC.unpack_from(mv, off)
            if off + 9 + length > foot:
                raise _Damaged("summary record past the footer")
            if op in (OP_SCHEMA, OP_CHANNEL):
                rec.ops[op](mv[: off + 9 + length], off + 9, off + 9 + length)
            off += 9 + length
        return start
    rec.scan.warnings.append(f"damaged summary at byte {start}: ignored")
    return foot


def scan_bytes(
    buf: bytes | memoryview,
    want: Callable[[str], bool] = lambda _t: True,
    sink: Sink | None = None,
    scan: Scan | None = None,
    seq_sink: SeqSink | None = None,
) -> Scan:
    """Scan an MCAP image. With `sink` (or `seq_sink`, which also gets each message's
    sequence), kept messages go to it instead of into the Scan."""
    mv = memoryview(buf)
    if bytes(mv[: len(MAGIC)]) != MAGIC:
        raise ScanError("empty file" if len(mv) == 0 else "not an MCAP file (bad magic)")
    if sink is not None and seq_sink is None:
        plain = sink
        seq_sink = lambda c, _s, lt, pt, d: plain(c, lt, pt, d)  # noqa: E731
    scan = scan if scan is not None else Scan()
    rec = _Records(scan, want, seq_sink)
    foot = len(mv) - len(MAGIC) - 29  # finished: footer and closing magic at the end
    scan.finished = foot >= len(MAGIC) and bytes(mv[-len(MAGIC) :]) == MAGIC
    scan.finished = scan.finished and _REC.unpack_from(mv, foot) == (OP_FOOTER, 20)
    rec.top(mv, len(MAGIC), _summary(rec, mv, foot) if scan.finished else len(mv))
    return scan


def scan_file(
    path: str,
    want: Callable[[str], bool] = lambda _t: True,
    sink: Sink | None = None,
    scan: Scan | None = None,
    seq_sink: SeqSink | None = None,
) -> Scan:
    """Scan a file through a memory map (a camera file is never read into RAM whole)."""
    with mapped(path) as view:
        return scan_bytes(view, want, sink, scan, seq_sink)
