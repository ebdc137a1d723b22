"""ruff and mypy are part of the test run.

They run through this interpreter (`python -m ruff`, `python -m mypy`), so they
are found wherever the [test] extra is installed, on PATH or not; they are
test dependencies, so a missing one is a failure, never a skip.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from .conftest import ROOT

PY = [sys.executable, "-m"]


@pytest.mark.parametrize(
    "cmd",
    [
        pytest.param([*PY, "ruff", "check", "."], id="ruff-check"),
        pytest.param([*PY, "ruff", "format", "--check", "."], id="ruff-format"),
        # packages and options from [tool.mypy] in pyproject.toml
        pytest.param([*PY, "mypy"], id="mypy"),
        # the bottom layer and the notebook API are typed strictly
        pytest.param(
            [*PY, "mypy", "--strict", "recorder", "analysis"], id="mypy-strict-recorder-analysis"
        ),
    ],
)
def test_tool_is_clean(cmd: list[str]) -> None:
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"{' '.join(cmd[2:])} failed:\n{r.stdout}{r.stderr}"
