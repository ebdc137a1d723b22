"""A lean, tolerant reader of MCAP records for analysis.

The `mcap` library builds an object per record; for reports over many files
we only want a few channels' payload bytes. This scanner walks the records of
the data section with `struct`, decompresses chunks, and keeps (log_time,
publish_time, data) only for the channels asked for. It never trusts a length
it cannot satisfy: a file cut off mid-record (a recorder killed mid-write)
ends the scan there, and a torn zstd chunk is decompressed as far as its
bytes go, so the complete messages in it are salvaged.

Record layouts are those of the MCAP specification (little-endian).
"""

from __future__ import annotations

import contextlib
import mmap
import struct
from collections.abc import Callable
from dataclasses import dataclass, field

import zstandard

from recorder.errors import ScanError

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = (
    0x01,
    0x02,
    0x03,
    0x04,
    0x05,
    0x06,
)
OP_METADATA, OP_DATA_END = 0x0C, 0x0F

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK = struct.Struct("<QQQI")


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
    # per channel: parallel lists of log times, publish times, payloads
    log: dict[int, list[int]] = field(default_factory=dict)
    pub: dict[int, list[int]] = field(default_factory=dict)
    data: dict[int, list[bytes]] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    finished: bool = False
    torn: str | None = None  # why the scan stopped early, if it did
    salvaged_from_torn_chunk: int = 0
    data_end_offset: int | None = None  # end of the last complete record of the data section


def _str(buf: bytes | memoryview, off: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    return bytes(buf[off : off + n]).decode(), off + n


def _map(buf: bytes | memoryview, off: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    end = off + n
    out = {}
    while off < end:
        k, off = _str(buf, off)
        v, off = _str(buf, off)
        out[k] = v
    return out, end


class _Records:
    """Handles the records found at top level or inside chunks."""

    def __init__(self, scan: Scan, want: Callable[[str], bool], sink: Sink | None = None) -> None:
        self.scan = scan
        self.want = want
        self.sink = sink
        self.keep: set[int] = set()

    def schema(self, buf: memoryview, off: int) -> None:
        (sid,) = _U16.unpack_from(buf, off)
        name, o = _str(buf, off + 2)
        enc, o = _str(buf, o)
        (n,) = _U32.unpack_from(buf, o)
        self.scan.schemas[sid] = (name, enc, bytes(buf[o + 4 : o + 4 + n]))

    def channel(self, buf: memoryview, off: int) -> None:
        cid, sid = struct.unpack_from("<HH", buf, off)
        topic, o = _str(buf, off + 4)
        enc, o = _str(buf, o)
        meta, _ = _map(buf, o)
        sname = self.scan.schemas.get(sid, ("", "", b""))[0]
        self.scan.channels[cid] = ChannelInfo(cid, topic, enc, sname, sid, meta)
        self.scan.counts.setdefault(cid, 0)
        if self.want(topic):
            self.keep.add(cid)
            s = self.scan
            s.log.setdefault(cid, [])
            s.pub.setdefault(cid, [])
            s.data.setdefault(cid, [])

    def records(self, buf: memoryview, off: int, end: int, top: bool) -> int:
        """Walk records in buf[off:end]; returns the offset after the last complete one."""
        scan = self.scan
        keep = self.keep
        counts = scan.counts
        while off + 9 <= end:
            op, length = _REC.unpack_from(buf, off)
            body = off + 9
            nxt = body + length
            if nxt > end:
                if top:
                    scan.torn = f"record at byte {off} cut off ({end - body} of {length} bytes)"
                return off
            if op == OP_MESSAGE:
                cid, _seq, lt, pt = _MSG.unpack_from(buf, body)
                counts[cid] = counts.get(cid, 0) + 1
                if cid in keep:
                    if self.sink is not None:
                        self.sink(cid, lt, pt, buf[body + 22 : nxt])
                    else:
                        scan.log[cid].append(lt)
                        scan.pub[cid].append(pt)
                        scan.data[cid].append(bytes(buf[body + 22 : nxt]))
            elif op == OP_CHUNK and top:
                self.chunk(buf, body, nxt)
            elif op == OP_CHANNEL:
                self.channel(buf, body)
            elif op == OP_SCHEMA:
                self.schema(buf, body)
            elif op == OP_METADATA:
                name, o = _str(buf, body)
                scan.metadata[name], _ = _map(buf, o)
            elif op == OP_DATA_END and top:
                scan.data_end_offset = off
            elif op == OP_FOOTER and top:
                scan.finished = True
                return int(nxt)
            off = nxt
        if top and off < end and not scan.finished:
            scan.torn = f"file ends inside a record header at byte {off}"
        return off

    def chunk(self, buf: memoryview, body: int, end: int) -> None:
        _st, _et, usize, _crc = _CHUNK.unpack_from(buf, body)
        comp, o = _str(buf, body + 28)
        (n,) = _U64.unpack_from(buf, o)
        data = buf[o + 8 : min(o + 8 + n, end)]
        inner = _decompress(comp, data, usize)
        self.records(memoryview(inner), 0, len(inner), top=False)

    def torn_chunk(self, buf: memoryview, body: int, avail_end: int) -> int:
        """Salvage the complete messages of a chunk whose bytes stop early."""
        try:
            _st, _et, usize, _crc = _CHUNK.unpack_from(buf, body)
            comp, o = _str(buf, body + 28)
            data = buf[o + 8 : avail_end]
            inner = _decompress(comp, data, usize, partial=True)
        except (struct.error, zstandard.ZstdError, UnicodeDecodeError, ValueError):
            return 0
        before = sum(self.scan.counts.values())
        self.records(memoryview(inner), 0, len(inner), top=False)
        return sum(self.scan.counts.values()) - before


def _decompress(comp: str, data: memoryview, usize: int, partial: bool = False) -> bytes:
    if comp == "":
        return bytes(data)
    if comp == "zstd":
        if partial:
            d = zstandard.ZstdDecompressor().decompressobj()
            try:
                return d.decompress(bytes(data))
            except zstandard.ZstdError:
                return b""
        return zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=usize)
    if comp == "lz4":
        import lz4.frame

        out: bytes = lz4.frame.decompress(bytes(data))
        return out
    raise ScanError(f"unsupported chunk compression {comp!r}")


Sink = Callable[[int, int, int, memoryview], None]  # channel id, log, publish, data


def scan_bytes(
    buf: bytes | memoryview,
    want: Callable[[str], bool] = lambda _t: True,
    sink: Sink | None = None,
    scan: Scan | None = None,
) -> Scan:
    """Scan an MCAP image. With `sink`, kept messages go to it instead of into the Scan."""
    mv = memoryview(buf)
    if len(mv) == 0:
        raise ScanError("empty file")
    if bytes(mv[: len(MAGIC)]) != MAGIC:
        raise ScanError("not an MCAP file (bad magic)")
    scan = scan if scan is not None else Scan()
    rec = _Records(scan, want, sink)
    try:
        stop = rec.records(mv, len(MAGIC), len(mv), top=True)
    except (struct.error, zstandard.ZstdError, UnicodeDecodeError, ValueError) as e:
        scan.torn = f"unreadable record: {e}"
        return scan
    if scan.torn and stop + 9 <= len(mv):
        op, _length = _REC.unpack_from(mv, stop)
        if op == OP_CHUNK:
            scan.salvaged_from_torn_chunk = rec.torn_chunk(mv, stop + 9, len(mv))
    return scan


def scan_file(
    path: str,
    want: Callable[[str], bool] = lambda _t: True,
    sink: Sink | None = None,
    scan: Scan | None = None,
) -> Scan:
    """Scan a file through a memory map: a large camera file is never read into RAM whole."""
    with open(path, "rb") as f:
        try:
            mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        except ValueError:  # empty file: mmap refuses
            raise ScanError("empty file") from None
        view = memoryview(mm)
        try:
            return scan_bytes(view, want, sink, scan)
        finally:
            view.release()
            with contextlib.suppress(BufferError):
                mm.close()
