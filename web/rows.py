"""The dashboard's rows: one per trial file, analysed or not yet, and what they add up to.

`Listing` is the in-memory state behind every list: the analyses known (from the
SQLite cache and the indexer), the cheap facts of files not analysed yet
(recorder.quickinfo: finished or not, the `trial` metadata), and the rows of the
last listing. While nothing changes (no file, no analysis, no file starting or
stopping being live) a list request reuses the same rows, collapsed rows and
serialised answers (`memo`), so a warm list costs its folder listing.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from operator import attrgetter
from pathlib import Path
from typing import Any

from recorder.metadata import TrialMeta
from recorder.quickinfo import Progress, progress, quick_info

LIVE_S = 10.0  # an unfinished file modified this recently may be being recorded now
RECENT_S = 30.0  # ... if its newest message is this young (or it grew, or holds none yet)
LIVE_REANALYSE_S = 5.0  # a live file is analysed again at most this often
Listed = tuple[str, int, int]  # rel, size, mtime_ns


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
    live: bool = False  # unfinished and modified in the last LIVE_S: being recorded now
    analysed: bool = True  # False: the indexer has not analysed this version of the file yet
    meta: dict[str, Any] | None = None  # not analysed yet: the `trial` metadata's report fields
    entry_json: str | None = field(default=None, compare=False, repr=False)  # `entry` as JSON

    @property
    def status(self) -> str:
        if self.error is not None:
            return "starting" if self.live else "broken"  # live: no whole chunk yet
        return "finished" if self.finished else "unfinished"

    @property
    def recovered(self) -> bool:
        return self.rel.endswith(".recovered.mcap")


def collapse(rows: list[Row]) -> list[Row]:
    """One row per trial: rows with the same trial_id become the best one's row.

    The finished file wins over an unfinished one, a `*.recovered.mcap` over the
    unfinished original, a readable file over a broken one; the others are kept
    in the winner's `duplicates`. Files without a trial_id are their own trial.
    """
    by_rel = attrgetter("rel")
    count: dict[str, int] = {}
    for r in rows:
        if r.trial_id:
            count[r.trial_id] = count.get(r.trial_id, 0) + 1
    if all(n == 1 for n in count.values()):
        return sorted(rows, key=by_rel)  # one file per trial (the listing is sorted already)
    groups: dict[str, list[Row]] = {}
    out: list[Row] = []
    for r in rows:
        if r.trial_id and count[r.trial_id] > 1:
            groups.setdefault(r.trial_id, []).append(r)
        else:
            out.append(r)
    rank = {"finished": 0, "unfinished": 1, "starting": 1, "broken": 2}
    for members in groups.values():
        members.sort(key=lambda r: (rank[r.status], r.recovered, r.rel))
        best, others = members[0], members[1:]
        # a trial is analysed when every one of its files is (the winner may still change)
        done = all(o.analysed for o in members)
        out.append(replace(best, duplicates=tuple(o.rel for o in others), analysed=done))
    out.sort(key=by_rel)
    return out


@dataclass(frozen=True)
class _Quick:
    finished: bool
    trial_id: str | None
    meta: dict[str, Any] | None


def _quick(path: Path) -> _Quick:
    try:
        q = quick_info(path)
    except OSError:
        return _Quick(False, None, None)
    if q.trial is None:
        return _Quick(q.finished, None, None)
    tid = q.trial.get("trial_id", "").strip() or None
    return _Quick(q.finished, tid, TrialMeta.from_record(q.trial).report_fields(q.trial))


class Listing:
    def __init__(self, done: dict[str, Row]) -> None:
        self.done = done  # rel -> its last analysis (of the size and mtime in the row)
        self._done_at: dict[str, float] = {}  # rel -> when its last analysis arrived
        self._quick: dict[Listed, _Quick] = {}
        self._lock = threading.Lock()
        self.changed = threading.Condition(self._lock)  # notified on every new analysis
        self.generation = 0
        self._files: list[Listed] | None = None
        self._live: frozenset[str] = frozenset()
        self._rows: list[Row] = []
        self._collapsed: list[Row] | None = None
        self._memo: dict[Any, Any] = {}
        self.pending: list[Listed] = []  # files whose analysis is due, urgent ones first
        self.urgent: set[str] = set()
        self.gone: list[str] = []  # analysed files no longer in the folder
        # set by the indexer: it is failing (the waits end, what is waited for is analysed
        # in-process), or it is stopping (the server shuts down: the waits end)
        self.stalled = False
        self._growth: dict[str, tuple[int, float | None]] = {}  # rel -> size, when it grew
        self._progress: dict[str, Progress] = {}  # rel -> how far its records were walked
        self.stopping = False

    def halt(self, stalled: bool | None = None, stopping: bool = False) -> None:
        """The indexer is failing (or well again), or stopping: waiting pages stop waiting."""
        with self._lock:
            if stalled is not None:
                self.stalled = stalled
            self.stopping = self.stopping or stopping
            self.changed.notify_all()

    @property
    def halted(self) -> bool:
        return self.stalled or self.stopping

    def _current(self, f: Listed) -> Row | None:
        d = self.done.get(f[0])
        return d if d is not None and (d.size, d.mtime_ns) == (f[1], f[2]) else None

    def todo(self, files: list[Listed]) -> list[Listed]:
        """The files without an analysis of their current version."""
        with self._lock:
            return [f for f in files if self._current(f) is None]

    def update(self, root: Path, files: list[Listed]) -> list[Row]:
        """The rows of this listing of the folder (the last ones if nothing changed)."""
        now = time.time()
        with self._lock:
            clock = time.monotonic()
            live = frozenset(f[0] for f in files if self._is_live(root, f, now, clock))
            if files == self._files and live == self._live:
                return self._rows
            self._files, self._live = files, live
            self._bump()
            self._rows, self.pending = self._build(root, files, live)
            names = {f[0] for f in files}
            self.gone = [g for g in self.done if g not in names]
            for g in self.gone:
                del self.done[g]
            for g in [g for g in self._progress if g not in names]:
                del self._progress[g]
                self._growth.pop(g, None)
            listed = set(files)  # the metadata of versions no longer there is dropped
            self._quick = {f: q for f, q in self._quick.items() if f in listed}
            return self._rows

    def _is_live(self, root: Path, f: Listed, now: float, clock: float) -> bool:
        """Being recorded now: an unfinished MCAP file, modified in the last LIVE_S, that grew
        while listed in the last LIVE_S, or whose newest message is younger than RECENT_S, or
        that holds no message yet (starting). Garbage, an empty file or a recording left
        behind (killed, copied in: a fresh mtime, old messages, no growth) is not live."""
        rel, size, mtime = f
        if now - mtime / 1e9 >= LIVE_S or self._finished(root, f):
            self._growth.pop(rel, None)
            return False
        last = self._growth.get(rel)
        grew_at = None if last is None else (last[1] if last[0] == size else clock)
        self._growth[rel] = (size, grew_at)
        try:
            p = self._progress[rel] = progress(root / rel, self._progress.get(rel))
        except OSError:
            return False
        if not p.magic:
            return False
        if grew_at is not None and clock - grew_at < LIVE_S:
            return True
        return p.newest_ns is None or now - p.newest_ns / 1e9 < RECENT_S

    def _finished(self, root: Path, f: Listed) -> bool:
        d = self._current(f)
        if d is not None:
            return d.finished
        q = self._quick.get(f)
        if q is None:
            q = self._quick[f] = _quick(root / f[0])
        return q.finished

    def _build(
        self, root: Path, files: list[Listed], live: frozenset[str]
    ) -> tuple[list[Row], list[Listed]]:
        rows: list[Row] = []
        pending: list[Listed] = []
        clock = time.monotonic()
        for f in files:
            rel, size, mtime = f
            d = self.done.get(rel)
            if d is not None and (d.size, d.mtime_ns) == (size, mtime):
                rows.append(d if d.live == (rel in live) else replace(d, live=rel in live))
                continue
            if d is not None and rel in live:  # being recorded: its last analysis, for now
                rows.append(replace(d, size=size, mtime_ns=mtime, live=True))
                if clock - self._done_at.get(rel, 0.0) >= LIVE_REANALYSE_S:
                    pending.append(f)
                continue
            q = self._quick.get(f)
            if q is None:
                q = self._quick[f] = _quick(root / rel)
            rows.append(
                Row(
                    rel,
                    size,
                    mtime,
                    None,
                    None,
                    q.finished,
                    q.trial_id,
                    (),
                    rel in live,
                    False,
                    q.meta,
                )
            )
            pending.append(f)
        pending.sort(key=lambda f: f[0] not in self.urgent)
        return rows, pending

    def _bump(self) -> None:
        self.generation += 1
        self._collapsed = None
        self._memo.clear()

    def record(self, rows: list[Row]) -> None:
        """New analyses: they are the files' rows from the next listing on."""
        clock = time.monotonic()
        with self._lock:
            for r in rows:
                self.done[r.rel] = r
                self._done_at[r.rel] = clock
                self.urgent.discard(r.rel)
            self._files = None  # rebuild the rows on the next listing
            self._bump()
            self.changed.notify_all()

    def collapsed(self) -> list[Row]:
        """One row per trial, of the last listing."""
        with self._lock:
            if self._collapsed is None:
                self._collapsed = collapse(self._rows)
            return self._collapsed

    def status(self) -> dict[str, int]:
        rows = self.collapsed()
        return {"trials": len(rows), "analysed": sum(1 for r in rows if r.analysed)}

    def memo(self, key: Any, make: Callable[[list[Row]], Any]) -> Any:
        """`make(collapsed rows)`, computed once per state of the folder and analyses."""
        rows = self.collapsed()
        with self._lock:
            gen = self.generation
            hit = self._memo.get(key)
        if hit is not None and hit[0] == gen:
            return hit[1]
        value = make(rows)
        with self._lock:
            if self.generation == gen:
                self._memo[key] = (gen, value)
        return value

    def take_gone(self) -> list[str]:
        with self._lock:
            gone, self.gone = self.gone, []
            return gone

    def _analysed(self, rel: str) -> bool | None:
        r = next((r for r in self._rows if r.rel == rel), None)
        return None if r is None else r.analysed

    def wait_for(self, rel: str, rescan: Callable[[], object], timeout_s: float = 120.0) -> None:
        """Wait until the file `rel` (if listed) is analysed, asking for it first."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            self.urgent.add(rel)
            self.pending.sort(key=lambda f: f[0] not in self.urgent)
        rescan()
        while time.monotonic() < deadline:
            with self._lock:
                if self._analysed(rel) is not False or self.halted:
                    return
                self.changed.wait(0.25)
            rescan()

    def wait_all(self, rescan: Callable[[], object], timeout_s: float) -> None:
        """Wait until every listed file is analysed (or `timeout_s` passes)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if self.halted or all(r.analysed for r in self._rows):
                    return
                self.changed.wait(0.25)
            rescan()
