"""Regenerate the sample trial files and their golden reports.

    python sample_logs/make_samples.py            # trials + golden reports
    python sample_logs/make_samples.py --golden   # golden reports only

Trials are simulated (seeded, so identical every time on the same software)
through the recorder's own pipeline; the golden reports are what
`twip-report` says of them, and tests/test_golden.py holds the analysis to them.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

from sim.batch import matrix_specs, run_specs  # noqa: E402

# (scenario, payload g, controller, trials)
SET = [
    ("speed_bump", 20.0, "lqr", 2),
    ("speed_bump", 20.0, "pid", 2),
    ("seesaw", 20.0, "lqr", 2),
    ("seesaw", 20.0, "pid", 2),
    ("payload_pickup", 20.0, "lqr", 2),
    ("payload_pickup", 20.0, "pid", 2),
    ("speed_bump", 35.0, "pid", 1),
    ("flat", 0.0, "pid_published", 1),
]
SEED = 2026
UNFINISHED = "unfinished_speed_bump_20g_lqr.mcap"


def trials(out: Path = HERE, jobs: int | None = None) -> None:
    """Write the sample trials into `out` (byte for byte the same on the same software)."""
    for old in out.glob("*.mcap"):
        old.unlink()
    specs = []
    for i, (sc, pg, ctrl, n) in enumerate(SET):
        specs += matrix_specs(out, n, SEED + i, [sc], [pg], [ctrl])
    # a file as a killed recorder leaves it: a trial of its own (trial 3 of the
    # condition, its own trial_id), cut in the middle of its data
    cut = matrix_specs(out / ".unfinished", 3, SEED, ["speed_bump"], [20.0], ["lqr"])[-1]
    cut.path.parent.mkdir(exist_ok=True)
    run_specs([*specs, cut], jobs=jobs or os.cpu_count())
    data = cut.path.read_bytes()
    (out / UNFINISHED).write_bytes(data[: int(len(data) * 0.6)])
    shutil.rmtree(cut.path.parent)


def golden() -> None:
    out = HERE / "golden"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    files = sorted(p.relative_to(ROOT) for p in HERE.glob("*.mcap"))
    r = subprocess.run(
        [sys.executable, "-m", "analysis.cli", *map(str, files), "--json", "-"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    if r.returncode not in (0, 1):
        raise SystemExit(r.stderr)
    rep = json.loads(r.stdout)
    (out / "report.json").write_text(json.dumps(rep, indent=2, sort_keys=True) + "\n")
    print(f"golden report of {len(files)} files: {out / 'report.json'}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--golden", action="store_true", help="only regenerate the golden reports")
    a = ap.parse_args()
    if not a.golden:
        trials()
    golden()
