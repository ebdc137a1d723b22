"""Rewrite an unfinished trial file (recorder killed, power cut) as a finished, indexed one.

Only verified data is copied: the messages of chunks whose CRC checks out
(damaged chunks are skipped and duplicated ones counted once, as by every
reader, recorder/mcapscan.py), plus the complete messages of a torn last chunk
(its zstd frame decompressed as far as its bytes go). Each message keeps its
channel, log and publish times and `sequence`; the metadata records (the
`trial` record with its `trial_id` among them) are copied unchanged. The
copy is written by `TrialWriter`, so its chunks stay <= 1 MiB however large
the messages (camera frames), into a hidden temporary file in the same folder
that is renamed into place only when it is complete: a killed `--recover`
leaves no partial output. A file that is already finished is left alone:
nothing is written (`Recovered.output is None`). The original is never modified.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from recorder.errors import RecoverError, ScanError, WriteError, os_reason
from recorder.mcapscan import Scan, scan_file
from recorder.writer import SOFTWARE, TrialWriter


@dataclass(frozen=True)
class Recovered:
    source: Path
    output: Path | None  # None: nothing written (the file was already finished)
    messages: int
    salvaged_from_torn_chunk: int
    was_finished: bool
    warnings: list[str] = field(default_factory=list)  # damaged / duplicated chunks skipped

    def describe(self) -> str:
        """The one line `twip-record --recover` prints."""
        if self.output is None:
            return f"{self.source} is already finished; nothing to recover"
        skipped = f"; skipped: {'; '.join(self.warnings)}" if self.warnings else ""
        return (
            f"{self.source} was unfinished; {self.messages} messages written to {self.output}"
            f" ({self.salvaged_from_torn_chunk} salvaged from its torn last chunk){skipped}"
        )


def default_output(path: Path) -> Path:
    return path.with_name(path.stem + ".recovered.mcap")


def recover(path: str | Path, output: str | Path | None = None) -> Recovered:
    src = Path(path)
    dst = Path(output) if output is not None else default_output(src)
    try:
        probe = scan_file(str(src), want=lambda _t: False)
    except OSError as e:
        raise RecoverError(f"cannot read: {os_reason(e)}", src) from e
    except ScanError as e:
        raise RecoverError(f"cannot read: {e.reason}", src) from e
    if probe.finished:
        return Recovered(src, None, sum(probe.counts.values()), 0, True, probe.warnings)
    if dst.exists():
        raise RecoverError("exists: remove it or choose another --output", dst)
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{dst.name}.", suffix=".partial", dir=dst.parent)
    except OSError as e:
        raise RecoverError(f"cannot create a file here: {os_reason(e)}", dst.parent) from e
    tmp = Path(tmp_name)
    try:
        scan = _copy(src, os.fdopen(fd, "wb"), tmp)
        if sum(scan.counts.values()) == 0:
            raise RecoverError("no complete message to recover", src)
        _place(tmp, dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    count = sum(scan.counts.values())
    return Recovered(src, dst, count, scan.salvaged_from_torn_chunk, False, scan.warnings)


def _copy(src: Path, stream: IO[bytes], tmp: Path) -> Scan:
    """Copy the verified messages of `src` through a TrialWriter on `stream`."""
    scan = Scan()
    lib = f"{SOFTWARE} (recovered)"
    try:
        w = TrialWriter(tmp, flush_interval_s=3600, stream=stream, library=lib)
    except WriteError as e:
        stream.close()
        raise RecoverError(f"cannot write: {e.reason}", tmp) from e
    topics: dict[int, str] = {}

    def sink(cid: int, seq: int, log: int, pub: int, data: memoryview) -> None:
        topic = topics.get(cid)
        if topic is None:
            info = scan.channels[cid]
            name, enc, sdata = scan.schemas.get(info.schema_id, ("", "", b""))
            topic = topics[cid] = info.topic
            w.register_raw_channel(
                topic, name, enc, sdata, info.message_encoding, dict(info.metadata)
            )
        w.write_bytes(topic, bytes(data), log, pub, sequence=seq)

    try:
        scan_file(str(src), seq_sink=sink, scan=scan)
        for name, meta in scan.metadata.items():
            w.metadata(name, meta)
        w.close()
        os.fsync(stream.fileno())
    except (OSError, ScanError, WriteError) as e:
        w.abandon()
        reason = e.reason if isinstance(e, ScanError | WriteError) else os_reason(e)
        raise RecoverError(f"cannot recover: {reason}", src) from e
    finally:
        with contextlib.suppress(OSError):
            stream.close()
    return scan


def _place(tmp: Path, dst: Path) -> None:
    """Move the complete copy into place, never over an existing file."""
    try:
        os.link(tmp, dst)
    except FileExistsError:
        raise RecoverError("exists: remove it or choose another --output", dst) from None
    except OSError:  # a file system without hard links
        if dst.exists():
            raise RecoverError("exists: remove it or choose another --output", dst) from None
        os.replace(tmp, dst)
        return
    tmp.unlink()
