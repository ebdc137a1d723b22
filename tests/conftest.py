from __future__ import annotations

import os
import sys
from collections.abc import Generator
from pathlib import Path

import pytest

# pytester: tests/test_ci_skips.py runs pytest on small generated suites
pytest_plugins = ["pytester"]

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_logs"

# ---------------------------------------------------------------- CI: no skips
# In CI (CI=true) every tool the tests need is installed (.ci/run), so a skip
# means a test that did not run while the run looks green: it fails instead,
# with the skip's reason. This covers skipif/skip marks, pytest.skip() in a
# test or fixture, and whole modules skipped at import (importorskip).
# xfail is not a skip and stays as it is.
#
# The one skip that depends on the CI machine rather than on its packages:
# mounting a tmpfs needs privileges a container may not have; test_writer.py
# covers the full disk without one. Entries: node id -> start of the reason.
CI_ALLOWED_SKIPS: dict[str, str] = {
    "tests/test_reliability.py::test_full_disk_is_reported_loudly_and_the_robot_stopped": (
        "cannot mount a tmpfs here"
    ),
}


def in_ci() -> bool:
    return os.environ.get("CI") == "true"


def _skip_reason(longrepr: object) -> str:
    """The reason of a skip report (pytest keeps it as (path, lineno, 'Skipped: why'))."""
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        reason = str(longrepr[2])
    else:
        reason = str(longrepr)
    return reason.removeprefix("Skipped: ")


def _ci_skip_failure(nodeid: str, reason: str) -> str | None:
    """The failure message for a skip in CI, or None when the skip is allowed."""
    allowed = CI_ALLOWED_SKIPS.get(nodeid)
    if allowed is not None and reason.startswith(allowed):
        return None
    return f"skipped in CI (CI=true), which counts as a failure: {reason}"


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Generator[None, pytest.TestReport, pytest.TestReport]:
    rep = yield
    if in_ci() and rep.skipped and not hasattr(rep, "wasxfail"):
        msg = _ci_skip_failure(rep.nodeid, _skip_reason(rep.longrepr))
        if msg is not None:
            rep.outcome = "failed"
            rep.longrepr = msg
    return rep


@pytest.hookimpl(wrapper=True)
def pytest_make_collect_report(
    collector: pytest.Collector,
) -> Generator[None, pytest.CollectReport, pytest.CollectReport]:
    rep = yield
    if in_ci() and rep.skipped:
        msg = _ci_skip_failure(rep.nodeid, _skip_reason(rep.longrepr))
        if msg is not None:
            rep.outcome = "failed"
            rep.longrepr = msg
    return rep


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
