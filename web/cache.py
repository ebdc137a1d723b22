"""The metrics cache: one SQLite file next to the trials, keyed by (path, size, mtime).

A file is analysed once; a list request only stats the folder and reads the
cache. A file that grows (still being recorded) or changes is re-analysed on
the next request. A file that cannot be analysed is cached as broken with its
reason, so it is shown as broken, not retried on every request.
"""

from __future__ import annotations

import json
import sqlite3
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from analysis.loader import TrialLoadError, load_trial
from analysis.metrics import MetricParams
from analysis.report import analyse

CACHE_NAME = ".twip-cache.sqlite"
SCHEMA_VERSION = 1


@dataclass(frozen=True)
class Row:
    rel: str  # path relative to the trials folder, '/'-separated
    size: int
    mtime_ns: int
    entry: dict[str, Any] | None  # the report entry (docs/report.md) when analysed
    error: str | None
    finished: bool

    @property
    def status(self) -> str:
        if self.error is not None:
            return "broken"
        return "finished" if self.finished else "unfinished"


def inside(root: Path, rel: str) -> Path | None:
    """The file `rel` under `root`, or None if it is not a trial file inside root.

    Resolving follows symlinks, so `..`, absolute paths and symlinks that lead
    out of the folder all end up outside it and are refused.
    """
    if not rel or "\x00" in rel:
        return None
    try:
        base = root.resolve()
        p = (base / rel).resolve()
    except (OSError, RuntimeError, ValueError):
        return None
    if not p.is_relative_to(base) or p == base or p.suffix != ".mcap" or not p.is_file():
        return None
    return p


class TrialCache:
    def __init__(self, root: Path, params: MetricParams | None = None) -> None:
        self.root = root
        self.params = params or MetricParams()
        self._lock = threading.Lock()
        self._db = sqlite3.connect(str(root / CACHE_NAME), check_same_thread=False)
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS trials (rel TEXT PRIMARY KEY, size INTEGER, "
            "mtime_ns INTEGER, entry TEXT, error TEXT, finished INTEGER, version INTEGER)"
        )
        self._db.commit()

    def files(self) -> list[tuple[str, int, int]]:
        base = self.root.resolve()
        out = []
        for p in sorted(self.root.rglob("*.mcap")):
            try:
                real = p.resolve()
                if not real.is_relative_to(base) or not real.is_file():
                    continue  # a symlink leading out of the folder
                st = real.stat()
            except OSError:
                continue
            out.append((p.relative_to(self.root).as_posix(), st.st_size, st.st_mtime_ns))
        return out

    def rows(self) -> list[Row]:
        """Every trial file under the folder, analysing what is new or changed."""
        files = self.files()
        with self._lock:
            cached = {
                r[0]: r
                for r in self._db.execute(
                    "SELECT rel, size, mtime_ns, entry, error, finished FROM trials "
                    "WHERE version = ?",
                    (SCHEMA_VERSION,),
                )
            }
        out = []
        stale = []
        for rel, size, mtime in files:
            c = cached.get(rel)
            if c is not None and c[1] == size and c[2] == mtime:
                out.append(
                    Row(rel, size, mtime, json.loads(c[3]) if c[3] else None, c[4], bool(c[5]))
                )
            else:
                stale.append((rel, size, mtime))
        for rel, size, mtime in stale:
            out.append(self._analyse(rel, size, mtime))
        gone = set(cached) - {f[0] for f in files}
        if gone:
            with self._lock:
                self._db.executemany("DELETE FROM trials WHERE rel = ?", [(g,) for g in gone])
                self._db.commit()
        out.sort(key=lambda r: r.rel)
        return out

    def _analyse(self, rel: str, size: int, mtime: int) -> Row:
        entry: dict[str, Any] | None = None
        error: str | None = None
        finished = False
        try:
            trial = load_trial(self.root / rel)
            finished = trial.finished
            entry = analyse(trial, self.params).as_dict()
            entry["file"] = rel
        except TrialLoadError as e:
            error = str(e)
        except Exception as e:
            error = f"could not analyse: {type(e).__name__}: {e}"
        row = Row(rel, size, mtime, entry, error, finished)
        with self._lock:
            self._db.execute(
                "INSERT OR REPLACE INTO trials VALUES (?, ?, ?, ?, ?, ?, ?)",
                (
                    rel,
                    size,
                    mtime,
                    json.dumps(entry) if entry else None,
                    error,
                    int(finished),
                    SCHEMA_VERSION,
                ),
            )
            self._db.commit()
        return row
