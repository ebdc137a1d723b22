"""One function over many files, across the machine's cores, with one progress bar.

`parallel_map(fn, items)` returns `fn(item)` for every item, in order. It uses a
process pool sized to the cores this process may run on (forked on Linux, so the
workers start at once with everything imported), with at least
`MIN_FILES_PER_WORKER` files a worker; one file, one core, a few files or
`jobs=1` run in this process. A worker that dies costs its own file only: the files the
broken pool did not finish are run again, each alone in a process of its own, and
the one that dies again gets `on_error(item, exc)`.
"""

from __future__ import annotations

import gc
import multiprocessing
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")


def cores() -> int:
    """The cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


# Below this many files a worker, a process costs more than it saves (forking a process
# that holds numpy, and the worker's first touches of the memory it shares, ~10-30 ms,
# against ~3 ms a trial file): fewer workers, down to none.
MIN_FILES_PER_WORKER = 16


def workers(n_items: int, jobs: int | None = None) -> int:
    """How many processes for `n_items` files: `jobs` if given (never more than the files);
    else one per core, as long as each gets `MIN_FILES_PER_WORKER` files."""
    if jobs is not None:
        return max(1, min(n_items, jobs))
    return max(1, min(cores(), n_items // MIN_FILES_PER_WORKER))


def _context() -> Any:
    """fork where it is safe and cheap (Linux, no other thread), else the platform's default."""
    if sys.platform.startswith("linux") and threading.active_count() == 1:
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context()


def parallel_map(
    fn: Callable[[T], R],
    items: Sequence[T],
    on_error: Callable[[T, BaseException], R],
    jobs: int | None = None,
    progress: bool = False,
) -> list[R]:
    """`fn` over `items` (module docstring); a progress bar on stderr when `progress`
    and stderr is a terminal."""
    n = workers(len(items), jobs)
    bar = Progress(len(items), progress)
    out: list[R] = []
    try:
        if n == 1:
            for it in items:
                out.append(fn(it))
                bar.step()
            return out
        ctx = _context()
        res: dict[int, R] = {}
        broken: list[int] = []
        size = max(1, -(-len(items) // (n * _BATCHES)))  # a few batches a worker: less IPC
        batches = [list(range(i, min(i + size, len(items)))) for i in range(0, len(items), size)]
        gc.freeze()  # the workers' collector never walks (so never copies) what they inherit
        try:
            ex = ProcessPoolExecutor(max_workers=n, mp_context=ctx)
            futures = {ex.submit(_batch, fn, [items[i] for i in b]): b for b in batches}
        finally:
            gc.unfreeze()
        with ex:
            for fut in as_completed(futures):
                idx = futures[fut]
                try:
                    res.update(zip(idx, fut.result(), strict=True))
                except BrokenProcessPool:  # a worker died: whose file it was is not known
                    broken += idx
                except Exception as exc:
                    res.update((i, on_error(items[i], exc)) for i in idx)
                for _ in idx:
                    bar.step()
        for i in sorted(broken):  # each file the dead pool left, alone in a process of its own
            with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as one:
                try:
                    res[i] = one.submit(fn, items[i]).result()
                except Exception as exc:
                    res[i] = on_error(items[i], exc)
        return [res[i] for i in range(len(items))]
    finally:
        bar.done()


_BATCHES = 4  # batches per worker


def _batch(fn: Callable[[T], R], items: list[T]) -> list[R]:
    return [fn(it) for it in items]


class Progress:
    """A progress bar on stderr when it is a terminal."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.n = total, 0
        self.enabled = enabled and total > 1 and sys.stderr.isatty()
        self.t0 = time.perf_counter()

    def step(self) -> None:
        self.n += 1
        if self.enabled:
            fill = int(30 * self.n / self.total)
            el = time.perf_counter() - self.t0
            sys.stderr.write(
                f"\r[{'#' * fill}{'.' * (30 - fill)}] {self.n}/{self.total} files {el:5.1f} s"
            )
            sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\r" + " " * 60 + "\r")
            sys.stderr.flush()
