"""Dashboard: a cold folder answers at once, is indexed in parallel, and a warm list is fast.

Targets (docs/performance.md), each against its baseline measured in the same run:

- cold, 1,000 distinct trials (copies of the sample logs, each with a trial_id
  of its own; no cache): the first page (`/`) in <= 1 s, and every trial
  analysed (`/api/status` polled until analysed == trials) in no more time than
  the naive loop a researcher would write over the same files: mcap's reader
  and `json.loads` over each file's telemetry, run here first, in this process;
- warm `/api/trials` on 10,000 trials in <= 300 ms: the cache holds the
  analyses of the samples (real ones, made here), one row for each of 10,000
  hard links to them, each row given a trial_id of its own: the warm list never
  reads the files, so their content does not matter, only their number.

Then the single flight (docs/web.md): the CPU time of the server and its
analysis workers (utime + stime from /proc) from 20 concurrent first requests
on a fresh folder until everything is analysed, against one request on another
fresh folder of the same files: one analysis per file makes the ratio about 1.

Every server is a real `twip-web` (uvicorn) started here. The files are
freshly written, so they are in the page cache: "cold" means no dashboard
cache, not a cold disk.
"""

from __future__ import annotations

import json
import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
N = 1000
N_WARM = 10_000
UUID = re.compile(rb"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}")


def wait_until_up(proc: subprocess.Popen[bytes], url: str, timeout_s: float = 60) -> None:
    """Wait for the server to answer; fail clearly if it exits or never does."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"bench_web: twip-web exited with {proc.returncode} at start")
        try:
            urllib.request.urlopen(url + "/openapi.json", timeout=5).read()
            return
        except OSError:
            time.sleep(0.02)
    raise SystemExit(f"bench_web: twip-web did not answer within {timeout_s:.0f} s")


def tree_cpu_s(pid: int) -> float:
    """CPU seconds of the process and every process under it (the analysis workers)."""
    total, todo = 0.0, [pid]
    while todo:
        p = todo.pop()
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            for task in Path(f"/proc/{p}/task").iterdir():
                todo.extend(int(c) for c in (task / "children").read_text().split())
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def trial_folder(d: Path, n: int) -> None:
    """`n` distinct trials: copies of the samples, each given a trial_id of its own
    (the samples' ids are replaced by ids of the same length, so no offset moves);
    plain copies would be one trial each, counted once by the dashboard."""
    samples = sorted((ROOT / "sample_logs").glob("2026*.mcap"))
    for i in range(n):
        src = samples[i % len(samples)]
        data = src.read_bytes()
        old = UUID.search(data)
        assert old is not None, f"{src}: no trial_id"
        new = str(uuid.uuid5(uuid.NAMESPACE_URL, f"bench-web/{i}")).encode()
        (d / f"{i:04d}_{src.name}").write_bytes(data.replace(old.group(), new))


def start_server(d: Path, *args: str) -> tuple[subprocess.Popen[bytes], str]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "web.cli", "--trials", str(d), "--port", str(port), *args],
        stderr=subprocess.DEVNULL,
        cwd=ROOT,
    )
    return proc, f"http://127.0.0.1:{port}"


def fetch(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=600) as r:
        body: bytes = r.read()
    return body


def status(url: str) -> dict[str, int]:
    s: dict[str, int] = json.loads(fetch(url + "/api/status"))
    return s


def naive_loop(d: Path) -> tuple[float, int]:
    """The baseline: mcap's reader and json.loads over every file's telemetry."""
    from mcap.reader import make_reader

    from recorder import contract

    t0 = time.perf_counter()
    samples = 0
    for p in sorted(d.glob("*.mcap")):
        with open(p, "rb") as f:
            for _s, _c, m in make_reader(f).iter_messages(topics=[contract.TELEMETRY.name]):
                json.loads(m.data)
                samples += 1
    return time.perf_counter() - t0, samples


def cold() -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        trial_folder(d, N)
        naive, samples = naive_loop(d)
        print(
            f"web: naive loop (mcap reader + json.loads) over {N} files: {naive:.2f} s, "
            f"{samples / naive:,.0f} telemetry samples/s"
        )
        launched = time.perf_counter()
        proc, url = start_server(d)
        try:
            wait_until_up(proc, url)
            up = time.perf_counter()
            page = fetch(url + "/")
            first_page = time.perf_counter() - up
            t1 = time.perf_counter()
            body = json.loads(fetch(url + "/api/trials"))
            first_api = time.perf_counter() - t1
            shown = sum(1 for t in body["trials"] if t["analysed"])
            while (s := status(url))["analysed"] < s["trials"]:
                time.sleep(0.05)
            done = time.perf_counter()
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    assert s["trials"] == N, s
    assert b"analysing" in page or shown == N
    all_s, all_launch = done - up, done - launched
    workers = len(os.sched_getaffinity(0))
    print(
        f"web: cold, {N} trials: first page {first_page * 1e3:.0f} ms "
        f"(then /api/trials {first_api * 1e3:.0f} ms, {shown} analysed by then); "
        f"target <= 1 s [{'ok' if first_page <= 1 else 'MISSED'}]"
    )
    print(
        f"web: cold, {N} trials: all analysed {all_s:.2f} s after the server answered "
        f"({all_launch:.2f} s after launch), {workers} workers; naive loop {naive:.2f} s: "
        f"{naive / all_s:.2f}x; target <= the naive loop [{'ok' if all_s <= naive else 'MISSED'}]"
    )
    return {
        "naive_s": naive,
        "first_page_ms": first_page * 1e3,
        "first_api_ms": first_api * 1e3,
        "all_analysed_s": all_s,
    }


def seed_warm(d: Path, n: int) -> None:
    """`n` hard links to the samples, and the cache rows of their real analyses."""
    from analysis.metrics import MetricParams
    from web.cache import TrialCache, analyse_file

    samples = sorted((ROOT / "sample_logs").glob("2026*.mcap"))
    cache = TrialCache(d, MetricParams())
    done = {p.name: analyse_file(p.parent, p.name, cache.params) for p in samples}
    results = []
    for i in range(n):
        src = samples[i % len(samples)]
        rel = f"{i:05d}_{src.name}"
        os.link(src, d / rel)
        entry, error, finished, tid = done[src.name]
        assert entry is not None and tid is not None, (src, error)
        new = str(uuid.uuid5(uuid.NAMESPACE_URL, f"bench-web-warm/{i}"))
        e = json.loads(entry)
        e["file"], e["trial_id"] = rel, new
        st = (d / rel).stat()
        results.append((rel, st.st_size, st.st_mtime_ns, (json.dumps(e), error, finished, new)))
    cache.record(results)


def warm() -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        seed_warm(d, N_WARM)
        proc, url = start_server(d)
        try:
            wait_until_up(proc, url)
            t0 = time.perf_counter()
            body = fetch(url + "/api/trials")
            first = time.perf_counter() - t0
            got = json.loads(body)
            assert got["count"] == N_WARM, got["count"]
            assert all(t["analysed"] for t in got["trials"])
            api = []
            for _ in range(10):
                t1 = time.perf_counter()
                fetch(url + "/api/trials")
                api.append(time.perf_counter() - t1)
            t2 = time.perf_counter()
            fetch(url + "/api/trials?sort=peak&order=desc")
            sorted_ms = (time.perf_counter() - t2) * 1e3
            t3 = time.perf_counter()
            fetch(url + "/")
            html_ms = (time.perf_counter() - t3) * 1e3
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    a, f = statistics.median(api) * 1e3, first * 1e3
    print(
        f"web: warm, {N_WARM} trials: /api/trials first {f:.0f} ms ({len(body) / 1e6:.1f} MB), "
        f"then median {a:.0f} ms; sorted by peak (first) {sorted_ms:.0f} ms; "
        f"HTML page {html_ms:.0f} ms; target <= 300 ms [{'ok' if max(f, a) <= 300 else 'MISSED'}]"
    )
    return {"warm_first_ms": f, "warm_api_ms": a, "warm_sorted_ms": sorted_ms, "html_ms": html_ms}


def first_load_cpu(files: int, concurrent: int) -> float:
    """CPU seconds of the server and its workers from `concurrent` simultaneous first
    /api/trials on a fresh folder until every file is analysed."""
    from concurrent.futures import ThreadPoolExecutor

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        trial_folder(d, files)
        proc, url = start_server(d)
        try:
            wait_until_up(proc, url)
            before = tree_cpu_s(proc.pid)
            with ThreadPoolExecutor(concurrent) as pool:
                list(pool.map(lambda _: fetch(url + "/api/trials"), range(concurrent)))
            while (s := status(url))["analysed"] < s["trials"]:
                time.sleep(0.05)
            return tree_cpu_s(proc.pid) - before
        finally:
            proc.terminate()
            proc.wait(timeout=30)


def single_flight(files: int = 100) -> dict[str, float]:
    one, twenty = first_load_cpu(files, 1), first_load_cpu(files, 20)
    print(
        f"web: {files} new trials: server + workers CPU until all analysed, 1 first request "
        f"{one:.2f} s, 20 concurrent {twenty:.2f} s: {twenty / one:.2f}x "
        f"[{'ok' if twenty / one < 2 else 'MISSED'}]"
    )
    return {"cpu_1_s": one, "cpu_20_s": twenty, "cpu_ratio": twenty / one}


def main() -> dict[str, float]:
    return {**cold(), **warm(), **single_flight()}


if __name__ == "__main__":
    parts = {"--cold": cold, "--warm": warm, "--single-flight": single_flight}
    if sys.argv[1:] and sys.argv[1] in parts:
        parts[sys.argv[1]]()
    else:
        main()
