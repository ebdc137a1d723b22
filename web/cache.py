"""The metrics cache: one SQLite file next to the trials.

A row is keyed by the file (path, size, mtime) and by what computed it: the
twip version and the metric parameters (`analysis_key`), so an upgrade or other
parameters re-analyse instead of showing stale metrics. A file is analysed once;
a list request only stats the folder and reads the cache. A file that grows
(still being recorded) or changes is re-analysed on the next request. A file
that cannot be analysed, for any reason, is cached as broken with a one-line
reason (the traceback goes to the server's log), so it is shown as broken, not
retried on every request and never a server error.

One analysis per file at a time: concurrent requests that find the same file
new wait for the one analysis under way (a lock per file and key) and then read
its result, so 20 first requests cost about what one does.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import sqlite3
import stat
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from analysis.loader import load_trial
from analysis.metrics import MetricParams
from analysis.report import analyse
from recorder.campaign import discarded_files
from recorder.errors import TrialFileError, os_reason
from recorder.writer import SOFTWARE

CACHE_NAME = ".twip-cache.sqlite"
SCHEMA_VERSION = 2
TABLE = "analyses"
MAX_REASON = 300  # characters of a broken file's one-line reason
log = logging.getLogger("twip.web")


def analysis_key(params: MetricParams, software: str | None = None) -> str:
    """What a cached analysis depends on besides the file: schema, twip version, parameters."""
    blob = json.dumps(
        {"schema": SCHEMA_VERSION, "software": software or SOFTWARE, "params": params.as_dict()},
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def finite(v: Any) -> Any:
    """`v` with every NaN or infinite float replaced by None (strict JSON), recursively."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {str(k): finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [finite(x) for x in v]
    return v


def one_line(e: BaseException, failed: str = "could not analyse") -> str:
    """A one-line reason for an exception: what twip says, or what `failed`, its type and text."""
    if isinstance(e, TrialFileError):
        text = e.reason
    elif isinstance(e, OSError):
        text = os_reason(e)
    else:
        text = f"{failed}: {type(e).__name__}: {e}"
    text = " ".join(text.split())
    return text if len(text) <= MAX_REASON else text[: MAX_REASON - 1] + "…"


@dataclass(frozen=True)
class Row:
    rel: str  # path relative to the trials folder, '/'-separated
    size: int
    mtime_ns: int
    entry: dict[str, Any] | None  # the report entry (docs/report.md) when analysed
    error: str | None
    finished: bool
    trial_id: str | None = None  # the `trial` metadata's trial_id, if any
    duplicates: tuple[str, ...] = field(default=())  # other files of the same trial

    @property
    def status(self) -> str:
        if self.error is not None:
            return "broken"
        return "finished" if self.finished else "unfinished"

    @property
    def recovered(self) -> bool:
        return self.rel.endswith(".recovered.mcap")


def inside(root: Path, rel: str) -> Path | None:
    """The file `rel` under `root`, or None if it is not a trial file inside root.

    Resolving follows symlinks, so `..`, absolute paths and symlinks that lead
    out of the folder all end up outside it and are refused; so are symlink
    loops, names too long for the file system, and anything but a regular file.
    """
    if not rel or "\x00" in rel:
        return None
    try:
        base = root.resolve()
        p = (base / rel).resolve()
        if not p.is_relative_to(base) or p == base or p.suffix != ".mcap":
            return None
        if not stat.S_ISREG(p.stat().st_mode):
            return None
    except (OSError, RuntimeError, ValueError):
        return None
    return p


def collapse(rows: list[Row]) -> list[Row]:
    """One row per trial: rows with the same trial_id become the best one's row.

    The finished file wins over an unfinished one, a `*.recovered.mcap` over the
    unfinished original, a readable file over a broken one; the others are kept
    in the winner's `duplicates`. Files without a trial_id are their own trial.
    """
    groups: dict[str, list[Row]] = {}
    out: list[Row] = []
    for r in rows:
        if r.trial_id:
            groups.setdefault(r.trial_id, []).append(r)
        else:
            out.append(r)
    rank = {"finished": 0, "unfinished": 1, "broken": 2}
    for members in groups.values():
        members.sort(key=lambda r: (rank[r.status], r.recovered, r.rel))
        best, others = members[0], members[1:]
        out.append(replace(best, duplicates=tuple(o.rel for o in others)))
    out.sort(key=lambda r: r.rel)
    return out


def _walk(root: Path) -> list[Path]:
    """Every `*.mcap` name under root (subfolders too, symlinked folders not followed)."""
    found: list[Path] = []

    def onerror(e: OSError) -> None:
        log.warning("twip-web: cannot list %s: %s", e.filename, os_reason(e))

    for top, dirs, names in os.walk(root, onerror=onerror, followlinks=False):
        dirs.sort()
        found.extend(Path(top) / n for n in sorted(names) if n.endswith(".mcap"))
    return found


class TrialCache:
    def __init__(self, root: Path, params: MetricParams | None = None) -> None:
        self.root = root
        self.params = params or MetricParams()
        self.key = analysis_key(self.params)
        self._lock = threading.Lock()  # the SQLite connection
        self._flights: dict[tuple[str, int, int], threading.Lock] = {}
        self._flights_lock = threading.Lock()
        self._db = sqlite3.connect(str(root / CACHE_NAME), check_same_thread=False)
        self._db.execute(
            f"CREATE TABLE IF NOT EXISTS {TABLE} (rel TEXT PRIMARY KEY, size INTEGER, "
            "mtime_ns INTEGER, key TEXT, entry TEXT, error TEXT, finished INTEGER, trial_id TEXT)"
        )
        self._db.execute("DROP TABLE IF EXISTS trials")  # schema 1: keyed without the version
        self._db.commit()

    def files(self) -> list[tuple[str, int, int]]:
        """(rel, size, mtime_ns) of every regular `.mcap` file inside the folder."""
        try:
            base = self.root.resolve()
        except (OSError, RuntimeError):
            return []
        out = []
        skip: dict[Path, set[Path]] = {}  # folder -> its campaign's partial files
        for p in _walk(self.root):
            try:
                real = p.resolve()
                if not real.is_relative_to(base):
                    continue  # a symlink leading out of the folder
                folder = real.parent
                if folder not in skip:
                    skip[folder] = discarded_files(folder)
                if real in skip[folder]:
                    continue  # the partial file of an interrupted campaign trial
                st = real.stat()
            except (OSError, RuntimeError, ValueError):
                continue  # a symlink loop, a dangling link, a file deleted meanwhile
            if not stat.S_ISREG(st.st_mode):
                continue  # a FIFO, a device, a folder named x.mcap
            rel = p.relative_to(self.root).as_posix()
            try:
                rel.encode("utf-8")
            except UnicodeEncodeError:  # a name no URL or JSON can carry
                log.warning("twip-web: skipping %r: its name is not UTF-8", rel)
                continue
            out.append((rel, st.st_size, st.st_mtime_ns))
        return out

    def _cached(self) -> dict[str, tuple[Any, ...]]:
        with self._lock:
            return {
                r[0]: r
                for r in self._db.execute(
                    f"SELECT rel, size, mtime_ns, entry, error, finished, trial_id FROM {TABLE} "
                    "WHERE key = ?",
                    (self.key,),
                )
            }

    def _lookup(self, rel: str, size: int, mtime: int) -> Row | None:
        with self._lock:
            c = self._db.execute(
                f"SELECT rel, size, mtime_ns, entry, error, finished, trial_id FROM {TABLE} "
                "WHERE rel = ? AND key = ?",
                (rel, self.key),
            ).fetchone()
        return _row(c) if c is not None and c[1] == size and c[2] == mtime else None

    def all_rows(self) -> list[Row]:
        """Every trial file under the folder, one row each, analysing what is new or changed."""
        files = self.files()
        cached = self._cached()
        out = []
        for rel, size, mtime in files:
            c = cached.get(rel)
            if c is not None and c[1] == size and c[2] == mtime:
                out.append(_row(c))
            else:
                out.append(self._analyse_once(rel, size, mtime))
        gone = set(cached) - {f[0] for f in files}
        if gone:
            with self._lock:
                self._db.executemany(f"DELETE FROM {TABLE} WHERE rel = ?", [(g,) for g in gone])
                self._db.commit()
        out.sort(key=lambda r: r.rel)
        return out

    def rows(self) -> list[Row]:
        """One row per trial (`collapse`): what the lists and the conditions count."""
        return collapse(self.all_rows())

    def _analyse_once(self, rel: str, size: int, mtime: int) -> Row:
        """The file's row: analysed here, or by the request already analysing it."""
        k = (rel, size, mtime)
        with self._flights_lock:
            flight = self._flights.setdefault(k, threading.Lock())
        try:
            with flight:
                done = self._lookup(rel, size, mtime)
                return done if done is not None else self._analyse(rel, size, mtime)
        finally:
            with self._flights_lock:
                if not flight.locked():
                    self._flights.pop(k, None)

    def _analyse(self, rel: str, size: int, mtime: int) -> Row:
        entry: dict[str, Any] | None = None
        error: str | None = None
        finished = False
        trial_id: str | None = None
        try:
            trial = load_trial(self.root / rel)
            finished = trial.finished
            tid = trial.trial_meta.get("trial_id")
            trial_id = tid.strip() if isinstance(tid, str) and tid.strip() else None
            entry = finite(analyse(trial, self.params).as_dict())
            entry["file"] = rel
            json.dumps(entry, allow_nan=False)  # it must be servable as it is
        except Exception as e:  # any failure is this file's, shown as broken
            if not isinstance(e, TrialFileError | OSError):
                log.exception("twip-web: %s: analysis failed", self.root / rel)
            entry, error = None, one_line(e)
        row = Row(rel, size, mtime, entry, error, finished, trial_id)
        with self._lock:
            self._db.execute(
                f"INSERT OR REPLACE INTO {TABLE} VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    rel,
                    size,
                    mtime,
                    self.key,
                    json.dumps(entry) if entry else None,
                    error,
                    int(finished),
                    trial_id,
                ),
            )
            self._db.commit()
        return row


def _row(c: tuple[Any, ...]) -> Row:
    entry = json.loads(c[3]) if c[3] else None
    return Row(c[0], c[1], c[2], entry, c[4], bool(c[5]), c[6])
