"""Issue 15's fast paths: files analysed in parallel with the same results as in one process,
one progress bar on a terminal, and command-line modules that import nothing heavy they do
not need (fresh interpreters, real subprocesses, a real pseudo-terminal)."""

from __future__ import annotations

import json
import os
import pty
import select
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

from analysis import load_trials
from analysis.pool import cores, parallel_map, workers

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = sorted((ROOT / "sample_logs").glob("2026*.mcap"))
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def _imported(code: str) -> list[str]:
    """The heavy modules loaded in a fresh interpreter after `code`."""
    probe = (
        f"import sys\n{code}\n"
        "heavy = ('cv2', 'rerun', 'numba', 'matplotlib', 'scipy', 'pandas', 'fastapi')\n"
        "print('HEAVY:', *(m for m in heavy if m in sys.modules))\n"
    )
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=ENV)
    assert r.returncode == 0, r.stderr
    return r.stdout.splitlines()[-1].split()[1:]


def test_recorder_cli_imports_nothing_heavy_until_a_command_needs_it() -> None:
    assert _imported("import recorder.cli") == []
    help_run = (
        "from recorder.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass"
    )
    assert _imported(help_run) == []


def test_report_cli_imports_nothing_heavy_for_a_plain_report(tmp_path: Path) -> None:
    # not cv2, rerun, numba, matplotlib, fastapi: only --html and --rerun need them; and
    # neither pandas nor scipy.stats: a report builds no DataFrame (issue 15's 1 s target)
    assert _imported("import analysis.cli") == []
    out = tmp_path / "r.json"
    run = f"from analysis.cli import main\nmain([{str(SAMPLES[0])!r}, '--json', {str(out)!r}])"
    assert _imported(run) == []
    assert json.loads(out.read_text())["trials"]


def test_load_trials_in_parallel_equals_one_process(tmp_path: Path) -> None:
    for f in SAMPLES[:6]:
        shutil.copy(f, tmp_path / f.name)
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file")
    one = load_trials(tmp_path, jobs=1)
    two = load_trials(tmp_path, jobs=2)
    pd.testing.assert_frame_equal(one, two)
    assert one.attrs["errors"] == two.attrs["errors"]
    assert [e["file"] for e in two.attrs["errors"]] == [str(tmp_path / "junk.mcap")]
    assert len(two) == 6


def _square(x: int) -> int:
    return x * x


def _fails(x: int) -> int:
    if x == 3:
        os._exit(7)  # the worker process dies
    return x


def test_parallel_map_keeps_order_and_sizes_to_the_files() -> None:
    assert parallel_map(_square, list(range(20)), lambda _x, _e: -1, jobs=2) == [
        x * x for x in range(20)
    ]
    assert workers(1) == 1 and workers(100, 3) == 3 and workers(2, 8) == 2
    assert workers(15) == 1  # a few files: a process would cost more than it saves
    assert workers(64) == min(cores(), 4)
    got = parallel_map(_fails, [1, 2, 3, 4, 5], lambda _x, _e: -1, jobs=2)
    assert got == [1, 2, -1, 4, 5]  # the file whose worker died is an error, only that one


def test_twip_report_draws_one_progress_bar_on_a_terminal(tmp_path: Path) -> None:
    master, slave = pty.openpty()
    exe = [sys.executable, "-m", "analysis.cli", *map(str, SAMPLES), "--json", str(tmp_path / "r")]
    p = subprocess.Popen(exe, stdin=slave, stdout=slave, stderr=slave, env=ENV, cwd=tmp_path)
    os.close(slave)
    buf = b""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        r, _w, _x = select.select([master], [], [], 0.5)
        if r:
            try:
                chunk = os.read(master, 65536)
            except OSError:
                break
            if not chunk:
                break
            buf += chunk
        elif p.poll() is not None:
            break
    p.wait(timeout=30)
    os.close(master)
    text = buf.decode(errors="replace")
    assert p.returncode == 0, text
    n = len(SAMPLES)
    assert f"{n}/{n} files" in text  # one bar, counting every file once
    assert text.count(f"] 1/{n} files") == 1
    # the piped run (not a terminal) draws none
    r2 = subprocess.run(exe, capture_output=True, text=True, env=ENV, cwd=tmp_path)
    assert r2.returncode == 0 and "files" not in r2.stderr.split("analysed")[0]
