"""Report speed: the whole matrix through `twip-report` (docs/performance.md: <= 3 s wall), and
load + metrics throughput against a naive per-message `json.loads` loop in the same run."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader

from analysis.loader import load_trial
from analysis.metrics import MetricParams
from analysis.report import analyse
from recorder import contract
from sim.batch import matrix_specs, run_specs

TOPICS = {
    contract.TELEMETRY.name,
    contract.TRIAL_EVENT.name,
    contract.ROBOT_EVENT.name,
    contract.LINK_STATS.name,
    contract.CLOCK_SYNC.name,
}


def naive_load(path: Path) -> int:
    """What a script would do: mcap's reader and json.loads per telemetry message."""
    n = 0
    with open(path, "rb") as f:
        for _s, _c, m in make_reader(f).iter_messages(topics=[contract.TELEMETRY.name]):
            d = json.loads(m.data)
            n += d["pitch_deg"] is not None
    return n


def main() -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        specs = matrix_specs(out, 5, 1)
        specs += matrix_specs(out, 5, 2, ["payload_pickup"], [20.0], ["lqr"])
        run_specs(specs, jobs=2)
        files = sorted(out.glob("*.mcap"))
        t0 = time.perf_counter()
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "analysis.cli",
                *map(str, files),
                "--jobs",
                "2",
                "--json",
                str(out / "r.json"),
            ],
            capture_output=True,
            text=True,
        )
        wall = time.perf_counter() - t0
        assert r.returncode == 0, r.stderr
        p = MetricParams()
        t1 = time.perf_counter()
        samples = 0
        for f in files:
            tr = load_trial(f, TOPICS)
            analyse(tr, p)
            samples += len(tr.telemetry)
        ours = samples / (time.perf_counter() - t1)
        t2 = time.perf_counter()
        n = sum(naive_load(f) for f in files)
        naive = n / (time.perf_counter() - t2)
    print(
        f"report: {len(files)} trial files through twip-report --jobs 2 in {wall:.2f} s wall "
        f"(process start included); target <= 3 s [{'ok' if wall <= 3 else 'MISSED'}]"
    )
    print(
        f"report: load + all metrics {ours:,.0f} telemetry samples/s vs naive per-message "
        f"json.loads loop (load only) {naive:,.0f} samples/s = {ours / naive:.1f}x"
    )
    return {"report_wall_s": wall, "samples_per_s": ours, "naive_samples_per_s": naive}


if __name__ == "__main__":
    main()
