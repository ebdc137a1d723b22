"""A trial file's bytes through a memory map, for the readers (a camera file is never read
into RAM whole). Only a regular file is a trial file."""

from __future__ import annotations

import contextlib
import mmap
import os
import stat
from collections.abc import Iterator

from recorder.errors import ScanError


@contextlib.contextmanager
def mapped(path: str) -> Iterator[memoryview]:
    """A trial file's bytes through a memory map; a `ScanError` from reading it names the path.
    Only a regular file is a trial file: anything else is a `ScanError` naming the path,
    checked before opening and opened non-blocking, so a swapped-in FIFO cannot hang."""
    regular(os.stat(path), path)
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        regular(st := os.fstat(fd), path)
        if st.st_size == 0:
            raise ScanError("empty file", path)
        mm = mmap.mmap(fd, 0, access=mmap.ACCESS_READ)
    finally:
        os.close(fd)
    view = memoryview(mm)
    try:
        yield view
    except ScanError as e:
        raise ScanError(e.reason, path) from None
    finally:
        view.release()
        with contextlib.suppress(BufferError):
            mm.close()


def regular(st: os.stat_result, path: str) -> None:
    if not stat.S_ISREG(st.st_mode):
        kinds = {stat.S_IFDIR: "a directory", stat.S_IFIFO: "a FIFO", stat.S_IFSOCK: "a socket"}
        kind = kinds.get(stat.S_IFMT(st.st_mode), "a device")
        raise ScanError(f"not a regular file ({kind}): only regular files are trial files", path)
