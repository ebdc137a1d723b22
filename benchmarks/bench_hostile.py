"""Hostile input: files per second through twip-report, and its max RSS, against good files.

Builds the hostile suite of tests/hostile.py (byte flips, zeroed chunks,
truncations, duplicated chunks, zip bombs of 1 GiB complete and 2 GiB torn,
huge declared lengths, NaN/inf/1e308, wrong types, bad JSON, a FIFO, a
symlink loop, a directory named x.mcap) beside good trials, then runs
`twip-report --json` over the hostile folder and, as the baseline in the same
run, over the same number of good files. Kill -9 loss over 10 runs is in
bench_reliability.py (`BENCH_TRIALS=10`).
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.hostile import make_hostile, report_measured  # noqa: E402

SAMPLES = ROOT / "sample_logs"


def _report(folder: Path) -> tuple[float, float, dict[str, list[object]]]:
    t0 = time.perf_counter()
    r, rss = report_measured([str(folder), "--json", "-"], folder.parent / "rss.txt", 1800)
    wall = time.perf_counter() - t0
    if "Traceback" in r.stderr:
        raise SystemExit(f"twip-report crashed:\n{r.stderr[-3000:]}")
    return wall, rss, json.loads(r.stdout)


def main() -> None:
    good = sorted(SAMPLES.glob("2026*_speed_bump_20g_lqr_t01.mcap"))[0]
    with tempfile.TemporaryDirectory() as tmp:
        hostile = Path(tmp) / "hostile"
        made = make_hostile(hostile, good)
        n = len(made)
        base = Path(tmp) / "good"
        base.mkdir()
        for i in range(n):
            shutil.copy(good, base / f"g{i:03d}.mcap")
        gw, grss, _ = _report(base)
        hw, hrss, rep = _report(hostile)
    print(f"hostile suite: {n} files ({len(rep['trials'])} salvaged, {len(rep['errors'])} named)")
    print(f"  twip-report: {hw:.2f} s wall, {n / hw:.1f} files/s, max RSS {hrss:.0f} MB")
    print(
        f"  baseline, {n} good files: {gw:.2f} s wall, {n / gw:.1f} files/s, max RSS {grss:.0f} MB"
    )
    print(f"  max RSS target < 500 MB: {'ok' if hrss < 500 else 'FAIL'}")


if __name__ == "__main__":
    main()
