"""The trials and their metrics: the folder's listing, and one SQLite cache next to the trials.

The list answers from what is cheap: each file's name, size and modification
time (web/folder.py, re-listed on every request, so new and changed files are
noticed without a restart) and its `trial` metadata (recorder.quickinfo, read
through the file's summary). Metrics come from the analyses: with the
background indexer running (web/indexer.py; the app starts it), a file not
analysed yet is a row with `analysed=False` until the indexer's result arrives;
without it (a `TrialCache` used on its own), a list analyses what is new
in-process before it answers.

A cached analysis is keyed by the file (path, size, mtime) and by what computed
it: the twip version and the metric parameters (`analysis_key`), so an upgrade
or other parameters re-analyse instead of showing stale metrics. A file is
analysed once; a file that changes is analysed again (a file still being
recorded keeps its last analysis while it grows, re-analysed now and then). A
file that cannot be analysed, for any reason, is cached as broken with a
one-line reason (the traceback goes to the server's log), so it is shown as
broken, not retried on every request and never a server error.

One analysis per file at a time: the indexer has one in flight per file, and
without it concurrent requests that find the same file new wait for the one
analysis under way (a lock per file and key) and then read its result.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import stat
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from analysis.loader import load_trial
from analysis.metrics import MetricParams
from analysis.report import analyse
from recorder.errors import TrialFileError, os_reason
from recorder.writer import SOFTWARE
from web.folder import Listed, list_folder, unchanged
from web.rows import Listing, Row, collapse
from web.store import Store

CACHE_NAME = ".twip-cache.sqlite"
SCHEMA_VERSION = 2
MAX_REASON = 300  # characters of a broken file's one-line reason
RELIST_S = 1.0  # with the indexer: a file that grows is seen within this (and RESCAN_S)
log = logging.getLogger("twip.web")
__all__ = ["Row", "TrialCache", "analysis_key", "collapse", "finite", "inside", "one_line"]
Result = tuple[str | None, str | None, bool, str | None]  # entry JSON, error, finished, trial_id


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


def analyse_file(root: Path, rel: str, params: MetricParams) -> Result:
    """One file's analysis as it is cached: (entry JSON, error, finished, trial_id).

    Never raises: whatever goes wrong is the file's, its reason in `error`.
    Runs in the indexer's worker processes, or in-process without the indexer.
    """
    entry: str | None = None
    error: str | None = None
    finished = False
    trial_id: str | None = None
    try:
        trial = load_trial(root / rel)
        finished = trial.finished
        tid = trial.trial_meta.get("trial_id")
        trial_id = tid.strip() if isinstance(tid, str) and tid.strip() else None
        e = finite(analyse(trial, params).as_dict())
        e["file"] = rel
        entry = json.dumps(e, allow_nan=False)  # it must be servable as it is
    except Exception as e:  # any failure is this file's, shown as broken
        if not isinstance(e, TrialFileError | OSError):
            log.exception("twip-web: %s: analysis failed", root / rel)
        entry, error = None, one_line(e)
    return entry, error, finished, trial_id


class TrialCache:
    def __init__(self, root: Path, params: MetricParams | None = None) -> None:
        self.root = root
        self.params = params or MetricParams()
        self.key = analysis_key(self.params)
        self._flights: dict[tuple[str, int, int], threading.Lock] = {}
        self._flights_lock = threading.Lock()
        # derived data: damaged or deleted, it is made again (web/store.py)
        self._store = Store(root / CACHE_NAME, refill=self._known)
        self.listing = Listing({r[0]: _row(r) for r in self._store.records(self.key)})
        self._listed_lock = threading.Lock()
        self._last_listed: tuple[float, dict[str, int], list[Listed]] | None = None
        # set by web.indexer.Indexer while it runs: analyses go to it, lists do not wait
        self.background: Callable[[], None] | None = None

    # --------------------------------------------------------------------- listing

    def files(self) -> list[Listed]:
        """(rel, size, mtime_ns) of every regular `.mcap` file inside the folder."""
        return list_folder(self.root)

    def _listed(self, full: bool) -> list[Listed]:
        """The folder's files. With the indexer, a listing younger than RELIST_S is reused
        while no folder has changed (a file added, removed or renamed is seen at once)."""
        if self.background is None:
            return self.files()
        with self._listed_lock:
            now = time.monotonic()
            last = self._last_listed
            if not full and last is not None and now - last[0] < RELIST_S and unchanged(last[1]):
                return last[2]
            folders: dict[str, int] = {}
            files = list_folder(self.root, folders)
            self._last_listed = (now, folders, files)
            return files

    def scan(self, full: bool = False) -> list[Row]:
        """Every file's row now, analysed or not (cheap: a listing and new files' metadata)."""
        rows = self.listing.update(self.root, self._listed(full))
        self.forget(self.listing.take_gone())
        if self.background is not None and self.listing.pending:
            self.background()  # wake the indexer
        return rows

    def all_rows(self, need: str | None = None) -> list[Row]:
        """Every trial file under the folder, one row each, sorted by name.

        Without the indexer, what is new or changed is analysed first. With it,
        rows not analysed yet are returned as they are, except `need`, a file
        whose analysis is waited for (a trial page).
        """
        if self.background is None:
            for rel, size, mtime in self.listing.todo(self.files()):
                self._analyse_once(rel, size, mtime)
            return self.scan()
        rows = self.scan()
        if need is not None:
            self.listing.wait_for(need, self.scan)
            rows = self.scan()
            if self.listing.stalled and not self.listing.stopping:  # analysed here, then
                for f in self.listing.todo(self._listed(False)):
                    if f[0] == need:
                        self._analyse_once(*f)
                        rows = self.scan()
        return rows

    def rows(self) -> list[Row]:
        """One row per trial (`collapse`): what the lists count."""
        if self.background is None:
            return collapse(self.all_rows())
        self.scan()
        return self.listing.collapsed()

    def analysed_rows(self, timeout_s: float = 600.0) -> list[Row]:
        """One row per trial, once every file is analysed (what the conditions need)."""
        if self.background is None:
            return self.rows()
        self.listing.wait_all(self.scan, timeout_s)
        if self.listing.stalled and not self.listing.stopping:  # the indexer fails: here
            for rel, size, mtime in self.listing.todo(self._listed(False)):
                self._analyse_once(rel, size, mtime)
        return self.rows()

    def status(self) -> dict[str, int]:
        """{"trials": N, "analysed": M}: rows listed, and how many of them are analysed."""
        self.scan()
        return self.listing.status()

    # --------------------------------------------------------------------- analyses

    def _known(self) -> list[tuple[Any, ...]]:
        """Every analysis known, as the store keeps it (to fill a store made again)."""
        return [
            (
                r.rel,
                r.size,
                r.mtime_ns,
                self.key,
                r.entry_json,
                r.error,
                int(r.finished),
                r.trial_id,
            )
            for r in (list(self.listing.done.values()) if hasattr(self, "listing") else [])
        ]

    def _lookup(self, rel: str, size: int, mtime: int) -> Row | None:
        done = self.listing.done.get(rel)
        return done if done is not None and (done.size, done.mtime_ns) == (size, mtime) else None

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
        """Analyse the file here, in this process, and record the result."""
        return self.record([(rel, size, mtime, analyse_file(self.root, rel, self.params))])[0]

    def record(self, results: list[tuple[str, int, int, Result]]) -> list[Row]:
        """Cache analyses (one commit for all of them) and make them the files' rows."""
        rows = [_row((rel, size, mtime, *res)) for rel, size, mtime, res in results]
        self.listing.record(rows)  # first: the pages have them whatever the store does
        self._store.put(
            [
                (rel, size, mtime, self.key, res[0], res[1], int(res[2]), res[3])
                for rel, size, mtime, res in results
            ]
        )
        return rows

    def forget(self, gone: list[str]) -> None:
        """Drop the cached analyses of files no longer in the folder."""
        if gone:
            self._store.delete(gone)


def _row(c: tuple[Any, ...]) -> Row:
    entry = json.loads(c[3]) if c[3] else None
    return Row(c[0], c[1], c[2], entry, c[4], bool(c[5]), c[6], entry_json=c[3] or None)
