"""Rewrite an unfinished trial file (recorder killed, power cut) as a finished, indexed one.

Every complete record is copied in file order, and the complete messages of a
torn last chunk are salvaged (its zstd frame is decompressed as far as its
bytes go). The original file is never modified.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType, Writer

from recorder.errors import RecoverError, ScanError
from recorder.mcapscan import Scan, scan_file
from recorder.writer import CHUNK_LIMIT, SOFTWARE


@dataclass(frozen=True)
class Recovered:
    source: Path
    output: Path
    messages: int
    salvaged_from_torn_chunk: int
    was_finished: bool


def default_output(path: Path) -> Path:
    return path.with_name(path.stem + ".recovered.mcap")


def recover(path: str | Path, output: str | Path | None = None) -> Recovered:
    src = Path(path)
    dst = Path(output) if output is not None else default_output(src)
    try:
        out = open(dst, "xb")
    except FileExistsError:
        raise RecoverError(f"{dst} exists: remove it or choose another --output") from None
    except OSError as e:
        raise RecoverError(f"cannot create {dst}: {e.strerror or e}") from e
    scan = Scan()
    w = Writer(out, chunk_size=CHUNK_LIMIT, compression=CompressionType.ZSTD)
    w.start(profile="", library=f"{SOFTWARE} (recovered)")
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    count = 0

    def sink(cid: int, log: int, pub: int, data: memoryview) -> None:
        nonlocal count
        ch = channels.get(cid)
        if ch is None:
            info = scan.channels[cid]
            sid = schemas.get(info.schema_id)
            if sid is None and info.schema_id in scan.schemas:
                name, enc, sdata = scan.schemas[info.schema_id]
                sid = schemas[info.schema_id] = w.register_schema(name, enc, sdata)
            ch = channels[cid] = w.register_channel(
                info.topic, info.message_encoding, sid or 0, info.metadata
            )
        w.add_message(ch, log, bytes(data), pub)
        count += 1

    try:
        scan_file(str(src), sink=sink, scan=scan)
    except (OSError, ScanError) as e:
        out.close()
        dst.unlink(missing_ok=True)
        raise RecoverError(f"cannot read {src}: {e}") from e
    for name, meta in scan.metadata.items():
        w.add_metadata(name, meta)
    w.finish()  # type: ignore[no-untyped-call,unused-ignore]
    out.close()
    if count == 0:
        dst.unlink(missing_ok=True)
        raise RecoverError(f"{src}: no complete message to recover")
    return Recovered(src, dst, count, scan.salvaged_from_torn_chunk, scan.finished)
