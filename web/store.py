"""The SQLite file next to the trials that keeps their analyses across restarts.

It is derived data: whatever happens to it, the dashboard goes on. A file that
is damaged when the server starts (not a database, truncated, unreadable) is
moved aside as `.twip-cache.sqlite.damaged` with a one-line notice and a new one
is made. A file deleted, replaced or damaged while the server runs is noticed on
the next read or write (any `sqlite3.DatabaseError`, or the file gone): it is
moved aside the same way and made again from what the server knows (`refill`),
and the write goes on. If no file can be made at all (a read-only folder), the
analyses are kept in memory only, with a notice.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sqlite3
import threading
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

TABLE = "analyses"
log = logging.getLogger("twip.web")
T = TypeVar("T")
Record = tuple[Any, ...]  # rel, size, mtime_ns, key, entry, error, finished, trial_id


def _notice(text: str) -> None:
    log.warning("twip-web: %s", text)


class Store:
    def __init__(
        self,
        path: Path,
        refill: Callable[[], Iterable[Record]] = list,
        notice: Callable[[str], None] = _notice,
    ) -> None:
        self.path = path
        self.refill = refill  # every analysis known, to write into a file made again
        self.notice = notice
        self._lock = threading.Lock()
        self.in_memory = False
        self._db = self._open()

    # --------------------------------------------------------------------- the file

    def _connect(self, where: str) -> sqlite3.Connection:
        db = sqlite3.connect(where, check_same_thread=False)
        try:
            db.execute("PRAGMA synchronous=NORMAL")
            db.execute(
                f"CREATE TABLE IF NOT EXISTS {TABLE} (rel TEXT PRIMARY KEY, size INTEGER, "
                "mtime_ns INTEGER, key TEXT, entry TEXT, error TEXT, finished INTEGER, "
                "trial_id TEXT)"
            )
            db.execute("DROP TABLE IF EXISTS trials")  # schema 1: keyed without the version
            db.execute(f"SELECT count(*) FROM {TABLE}").fetchone()  # readable through
            db.commit()
        except BaseException:
            db.close()
            raise
        return db

    def _open(self) -> sqlite3.Connection:
        self.in_memory = False
        try:
            return self._connect(str(self.path))
        except sqlite3.DatabaseError as e:
            if self.path.exists():
                self._move_aside(e)
                try:
                    return self._connect(str(self.path))
                except sqlite3.DatabaseError as e2:
                    e = e2
            self.notice(
                f"cache {self.path}: cannot be made ({e}); the analyses are kept in memory only"
            )
            self.in_memory = True
            return self._connect(":memory:")

    def _move_aside(self, e: BaseException) -> None:
        aside = self.path.with_name(self.path.name + ".damaged")
        try:
            os.replace(self.path, aside)
            where = f"moved aside to {aside.name}"
        except OSError:
            with contextlib.suppress(OSError):
                self.path.unlink()
            where = "discarded"
        for extra in ("-journal", "-wal", "-shm"):
            with contextlib.suppress(OSError):
                self.path.with_name(self.path.name + extra).unlink()
        self.notice(f"cache {self.path} is damaged ({e}): {where}, made again")

    def _reopen(self, e: BaseException | None) -> None:
        with contextlib.suppress(sqlite3.Error):
            self._db.close()
        if e is not None and self.path.exists():
            self._move_aside(e)
        elif e is None:
            self.notice(f"cache {self.path} was deleted: made again")
        self._db = self._open()
        try:
            self._db.executemany(
                f"INSERT OR REPLACE INTO {TABLE} VALUES (?, ?, ?, ?, ?, ?, ?, ?)", self.refill()
            )
            self._db.commit()
        except sqlite3.DatabaseError as e2:
            self.notice(f"cache {self.path}: cannot be written ({e2}); going on without it")

    def _do(self, op: Callable[[sqlite3.Connection], T], default: T) -> T:
        with self._lock:
            if not self.in_memory and not self.path.exists():
                self._reopen(None)
            try:
                return op(self._db)
            except sqlite3.DatabaseError as e:
                self._reopen(e)
            try:
                return op(self._db)
            except sqlite3.DatabaseError as e:
                self.notice(f"cache {self.path}: {e}; going on without it")
                return default

    # --------------------------------------------------------------------- use

    def records(self, key: str) -> list[Record]:
        """The cached analyses made with `key` (the rel, size, mtime and result columns)."""

        def op(db: sqlite3.Connection) -> list[Record]:
            return list(
                db.execute(
                    f"SELECT rel, size, mtime_ns, entry, error, finished, trial_id FROM {TABLE} "
                    "WHERE key = ?",
                    (key,),
                )
            )

        return self._do(op, [])

    def put(self, records: list[Record]) -> None:
        def op(db: sqlite3.Connection) -> None:
            db.executemany(
                f"INSERT OR REPLACE INTO {TABLE} VALUES (?, ?, ?, ?, ?, ?, ?, ?)", records
            )
            db.commit()

        self._do(op, None)

    def delete(self, rels: list[str]) -> None:
        def op(db: sqlite3.Connection) -> None:
            db.executemany(f"DELETE FROM {TABLE} WHERE rel = ?", [(g,) for g in rels])
            db.commit()

        self._do(op, None)
