"""The background indexer: every trial file analysed in parallel, while the pages answer.

A thread owns a process pool sized to the machine (one worker per core the
process may run on; `twip-web --workers N`). It lists the folder every
`RESCAN_S` seconds and whenever a request finds something new, and keeps the
pool busy with the files whose current version has no analysis, one analysis
per file at a time, a file a page waits for first. Each worker runs
`web.cache.analyse_file` (analysis.loader.load_trial + analysis.report.analyse);
the results go into the SQLite cache in batches (one commit for many) and
become the files' rows. Workers run at a lower priority (nice 5) so that the
server's own requests come first.

A worker that dies (a crash, the kernel's OOM killer) breaks the pool: it is
replaced, and the files that were in flight are analysed again one at a time,
so the file that kills a worker on its own is the one cached as broken, with
that reason; the others are unaffected.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import multiprocessing
import os
import queue
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from analysis.metrics import MetricParams
from web import cache as cache_mod
from web.cache import Result, TrialCache, one_line
from web.rows import Listed

RESCAN_S = 2.0  # the folder is listed at least this often
FLUSH_S = 0.25  # analyses are committed at least this often
FLUSH_N = 64  # ... or when this many are waiting
DIED = "could not analyse: the analysis process died (a crash, or out of memory)"
log = logging.getLogger("twip.web")


PARENT_POLL_S = 0.5  # how often a worker checks that its server is still there


def default_workers() -> int:
    """One worker per core this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _worker_start(parent: int) -> None:
    """A worker: lower priority, and gone with its server (`parent`, its pid, given by the
    server: a server killed while the worker was still starting is already gone here)."""
    with contextlib.suppress(OSError):
        os.nice(5)

    def watch() -> None:  # a server killed (kill -9, OOM) leaves no worker behind
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(0)

    threading.Thread(target=watch, name="twip-parent-watch", daemon=True).start()


def _work(root: str, rel: str, params: MetricParams) -> Result:
    return cache_mod.analyse_file(Path(root), rel, params)


class Indexer:
    def __init__(self, cache: TrialCache, workers: int | None = None) -> None:
        self.cache = cache
        self.workers = workers or default_workers()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._results: queue.SimpleQueue[tuple[int, Listed, Future[Result]]] = queue.SimpleQueue()
        self._flying: dict[str, Listed] = {}  # rel -> the version being analysed
        self._buffer: list[tuple[str, int, int, Result]] = []  # analysed, not committed yet
        self._buffered_at = 0.0
        self._struck: set[Listed] = set()  # in flight when a worker died: analysed alone
        self._pool: ProcessPoolExecutor | None = None
        self._pool_gen = 0
        self._thread: threading.Thread | None = None

    # --------------------------------------------------------------------- life

    def start(self) -> None:
        try:
            self._pool = self._new_pool()
        except (OSError, ImportError, NotImplementedError) as e:  # e.g. no /dev/shm
            log.warning("twip-web: no background indexer (%s); lists analyse in-process", e)
            return
        self.cache.background = self._wake.set
        self._thread = threading.Thread(target=self._run, name="twip-indexer", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self.cache.listing.halt(stopping=True)  # pages waiting for analyses answer now
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
        self.cache.background = None
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def _new_pool(self) -> ProcessPoolExecutor:
        self._pool_gen += 1
        return ProcessPoolExecutor(
            self.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_worker_start,
            initargs=(os.getpid(),),
        )

    # --------------------------------------------------------------------- loop

    def _run(self) -> None:
        last_scan = -RESCAN_S
        while not self._stop.is_set():
            try:
                if time.monotonic() - last_scan >= RESCAN_S:
                    self.cache.scan(full=True)
                    last_scan = time.monotonic()
                self._collect()
                if self._buffer and self._flush_due():
                    self.cache.record(self._buffer)
                    self._buffer = []
                    self.cache.scan()  # the rows, and what is still due
                    last_scan = time.monotonic()
                self._submit()
                if self.cache.listing.stalled:
                    self.cache.listing.halt(stalled=False)
            except Exception:  # the indexer must outlive anything; the pages still answer
                log.exception("twip-web: the indexer failed; going on")
                self.cache.listing.halt(stalled=True)  # what pages wait for: analysed there
                time.sleep(1.0)
            self._wake.wait(FLUSH_S if self._buffer or self._flying else RESCAN_S)
            self._wake.clear()
        try:
            self._collect()
            if self._buffer:
                self.cache.record(self._buffer)
        except Exception:
            log.exception("twip-web: the indexer failed while stopping")

    def _flush_due(self) -> bool:
        return (
            len(self._buffer) >= FLUSH_N
            or not self._flying
            or time.monotonic() - self._buffered_at >= FLUSH_S
            or any(b[0] in self.cache.listing.urgent for b in self._buffer)
        )

    def _done(self, gen: int, f: Listed, fut: Future[Result]) -> None:
        self._results.put((gen, f, fut))
        self._wake.set()

    def _collect(self) -> None:
        broken: list[Listed] = []
        while True:
            try:
                gen, f, fut = self._results.get_nowait()
            except queue.Empty:
                break
            if gen != self._pool_gen:
                continue  # from a pool already replaced
            self._flying.pop(f[0], None)
            if fut.cancelled():
                continue
            e = fut.exception()
            if isinstance(e, BrokenProcessPool):
                broken.append(f)
                continue
            res: Result = (None, one_line(e), False, None) if e is not None else fut.result()
            self._add(f, res)
        if broken:
            self._replace_pool(broken)

    def _add(self, f: Listed, res: Result) -> None:
        if not self._buffer:
            self._buffered_at = time.monotonic()
        self._buffer.append((*f, res))
        self._struck.discard(f)

    def _replace_pool(self, broken: list[Listed]) -> None:
        victims = broken + list(self._flying.values())
        self._flying.clear()
        log.warning("twip-web: an analysis process died with %d file(s) in flight", len(victims))
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = self._new_pool()
        if len(victims) == 1:  # it was alone: it is the one that kills its worker
            self._add(victims[0], (None, DIED, False, None))
            return
        self._struck.update(victims)

    def _submit(self) -> None:
        if self._pool is None or self._stop.is_set():
            return
        limit = 2 * self.workers  # the pool's queue never runs dry
        busy = {b[0] for b in self._buffer}
        for f in list(self.cache.listing.pending):
            if len(self._flying) >= limit:
                break
            if f[0] in self._flying or f[0] in busy:
                continue
            if f in self._struck and self._flying:
                continue  # alone, so that a file that kills its worker is known
            gen = self._pool_gen
            fut = self._pool.submit(_work, str(self.cache.root), f[0], self.cache.params)
            self._flying[f[0]] = f
            fut.add_done_callback(functools.partial(self._done, gen, f))
            if f in self._struck:
                break
