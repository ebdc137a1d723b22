"""Listing the trials folder: every trial file's name, size and modification time.

One `os.scandir` per folder and one `stat` per file, nothing resolved but
symlinks, so listing 10,000 files costs a few tens of milliseconds and can be
done on every request (which is how new and changed files are noticed). Kept
out: symlinks leading out of the folder (and dangling or looping ones), what is
not a regular file (a FIFO, a device, a folder named x.mcap), names that are not
UTF-8, and the partial files a campaign discarded (recorder.campaign).
Symlinked folders are not followed.
"""

from __future__ import annotations

import logging
import os
import stat
from pathlib import Path

from recorder.campaign import discarded_files
from recorder.errors import os_reason

log = logging.getLogger("twip.web")
Listed = tuple[str, int, int]  # rel ('/'-separated), size, mtime_ns


def list_folder(root: Path, folders: dict[str, int] | None = None) -> list[Listed]:
    """(rel, size, mtime_ns) of every regular `.mcap` file inside `root`, sorted by rel.

    `folders`, if given, gets each folder listed and its mtime (`unchanged`).
    """
    try:
        base = root.resolve()
    except (OSError, RuntimeError):
        return []
    out: list[Listed] = []
    todo: list[tuple[str, str]] = [(str(base), "")]  # real folder, its rel prefix
    isreg = stat.S_ISREG
    while todo:
        folder, prefix = todo.pop()
        try:
            if folders is not None:  # before the listing: a change during it is seen next time
                folders[folder] = os.stat(folder).st_mtime_ns
            with os.scandir(folder) as it:
                entries = list(it)
        except OSError as err:
            log.warning("twip-web: cannot list %s: %s", folder, os_reason(err))
            continue
        skip: set[Path] | None = None
        for d in entries:
            name = d.name
            try:
                if d.is_dir(follow_symlinks=False):  # the type from the listing: no stat
                    todo.append((d.path, f"{prefix}{name}/"))
                    continue
                if not name.endswith(".mcap"):
                    continue
                link = d.is_symlink()
                if link:
                    real = Path(d.path).resolve()
                    if not real.is_relative_to(base):
                        continue  # a symlink leading out of the folder
                    st = real.stat()
                else:
                    st = d.stat(follow_symlinks=False)
            except (OSError, RuntimeError, ValueError):
                continue  # a symlink loop, a dangling link, a file deleted meanwhile
            if not isreg(st.st_mode):
                continue  # a FIFO, a device, a folder named x.mcap
            if skip is None:
                skip = discarded_files(Path(folder))
            if skip and (real if link else Path(d.path).resolve()) in skip:
                continue  # the partial file of an interrupted campaign trial
            rel = prefix + name
            try:
                rel.encode("utf-8")
            except UnicodeEncodeError:  # a name no URL or JSON can carry
                log.warning("twip-web: skipping %r: its name is not UTF-8", rel)
                continue
            out.append((rel, st.st_size, st.st_mtime_ns))
    out.sort()
    return out


def unchanged(folders: dict[str, int]) -> bool:
    """Whether no folder has had a file added, removed or renamed since it was listed."""
    try:
        return all(os.stat(f).st_mtime_ns == m for f, m in folders.items())
    except OSError:
        return False
