"""Load speed (docs/performance.md): `load_trials` against the naive loop a researcher writes
(mcap's reader + json.loads per telemetry message, telemetry only), and `twip-report DIR`
wall time with process start, over the sample trials and over the report benchmark's
matrix (65 files), all in one run. Each figure is the best of `REPEATS`, interleaved; the
CPU time of both loops in one process is printed beside, a figure a busy machine moves less.

Targets (2 cores): load_trials >= 3x the naive loop (stretch 10x); twip-report over the
matrix <= 1 s wall."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader

from analysis import load_trials
from recorder import contract
from sim.batch import matrix_specs, run_specs

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 3


def naive_load(path: Path) -> int:
    """What a script would do: mcap's reader and json.loads per telemetry message."""
    n = 0
    with open(path, "rb") as f:
        for _s, _c, m in make_reader(f).iter_messages(topics=[contract.TELEMETRY.name]):
            d = json.loads(m.data)
            n += d["pitch_deg"] is not None
    return n


def _report_cmd(folder: Path, out: Path) -> list[str]:
    exe = Path(sys.executable).with_name("twip-report")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "analysis.cli"]
    return [*cmd, str(folder), "--json", str(out)]


def measure(name: str, folder: Path) -> dict[str, float]:
    files = sorted(folder.glob("*.mcap"))
    naive_s = ours_s = wall = naive_cpu = ours_cpu = float("inf")
    samples = 0
    for _ in range(REPEATS):
        c0 = time.process_time()
        sum(naive_load(f) for f in files)
        naive_cpu = min(naive_cpu, time.process_time() - c0)
        c0 = time.process_time()
        load_trials(files, jobs=1, progress=False)
        ours_cpu = min(ours_cpu, time.process_time() - c0)
        t0 = time.perf_counter()
        samples = sum(naive_load(f) for f in files)
        naive_s = min(naive_s, time.perf_counter() - t0)
        t0 = time.perf_counter()
        df = load_trials(files, progress=False)
        ours_s = min(ours_s, time.perf_counter() - t0)
        assert len(df) == len(files) and not df.attrs["errors"], df.attrs["errors"]
        t0 = time.perf_counter()
        r = subprocess.run(_report_cmd(folder, folder / "r.json"), capture_output=True, text=True)
        wall = min(wall, time.perf_counter() - t0)
        assert r.returncode == 0, r.stderr
    ratio = naive_s / ours_s
    ok = "ok" if ratio >= 3 else "MISSED"
    print(
        f"load: {name}, {len(files)} files, {samples:,} telemetry samples: naive loop "
        f"{naive_s * 1000:.0f} ms ({samples / naive_s:,.0f} samples/s); load_trials (all "
        f"metrics, every core) {ours_s * 1000:.0f} ms ({samples / ours_s:,.0f} samples/s) "
        f"= {ratio:.1f}x the naive loop; target >= 3x [{ok}], stretch 10x "
        f"[{'ok' if ratio >= 10 else 'not reached'}]"
    )
    print(
        f"load: {name}: CPU time in one process (less sensitive to a busy machine): naive "
        f"{naive_cpu / len(files) * 1000:.2f} ms/file, load_trials(jobs=1) "
        f"{ours_cpu / len(files) * 1000:.2f} ms/file = {naive_cpu / ours_cpu:.1f}x"
    )
    print(f"load: {name}: twip-report DIR {wall:.2f} s wall, process start included")
    return {f"{name}_naive_s": naive_s, f"{name}_load_trials_s": ours_s, f"{name}_ratio": ratio,
            f"{name}_report_wall_s": wall, f"{name}_cpu_ratio": naive_cpu / ours_cpu}  # fmt: skip


def main() -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        samples = Path(tmp) / "samples"
        samples.mkdir()
        for f in sorted((ROOT / "sample_logs").glob("2026*.mcap")):  # the finished trials
            shutil.copy(f, samples / f.name)
        out = measure("sample trials", samples)
        matrix = Path(tmp) / "matrix"
        specs = matrix_specs(matrix, 5, 1)
        specs += matrix_specs(matrix, 5, 2, ["payload_pickup"], [20.0], ["lqr"])
        run_specs(specs, jobs=2)
        out |= measure("matrix", matrix)
    wall = out["matrix_report_wall_s"]
    print(
        f"load: twip-report over the matrix {wall:.2f} s wall; target <= 1 s "
        f"[{'ok' if wall <= 1 else 'MISSED'}]"
    )
    return out


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
