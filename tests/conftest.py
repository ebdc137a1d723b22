from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_logs"


@pytest.fixture
def env() -> dict[str, str]:
    """Environment for subprocesses: this checkout importable, no colour, unbuffered."""
    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    e["PYTHONUNBUFFERED"] = "1"
    return e


def cli(name: str) -> list[str]:
    """Run a console script through this interpreter (works without the entry points)."""
    mod = {"twip-record": "recorder.cli", "twip-report": "analysis.cli", "twip-sim": "sim.cli"}[
        name
    ]
    return [sys.executable, "-m", mod]


@pytest.fixture(scope="session")
def small_trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One simulated speed-bump trial written by the batch path (fast, deterministic)."""
    from sim.batch import matrix_specs, run_specs

    out = tmp_path_factory.mktemp("trial")
    (spec,) = matrix_specs(out, 1, 7, ["speed_bump"], [20.0], ["lqr"])
    run_specs([spec], jobs=1)
    return spec.path
