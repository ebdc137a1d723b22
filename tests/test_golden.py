"""The report on the committed sample trials equals the committed golden report.

Regenerate both with `python sample_logs/make_samples.py` when the simulator or
the metrics change on purpose; `--golden` re-derives only the reports.
"""

from __future__ import annotations

import json
import math
import subprocess
from typing import Any

import pytest

from .conftest import ROOT, SAMPLES, cli


def close(a: Any, b: Any, path: str = "") -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{path}: keys {set(a) ^ set(b)}"
        for k in a:
            close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9), f"{path}: {a} != {b}"
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def test_report_matches_golden(env: dict[str, str]) -> None:
    golden = json.loads((SAMPLES / "golden" / "report.json").read_text())
    files = sorted(str(p.relative_to(ROOT)) for p in SAMPLES.glob("*.mcap"))
    assert len(files) >= 10
    r = subprocess.run(
        [*cli("twip-report"), *files, "--json", "-"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    close(json.loads(r.stdout), golden)


def test_sample_logs_are_small() -> None:
    total = sum(p.stat().st_size for p in SAMPLES.rglob("*") if p.is_file())
    assert total < 10 * 2**20


@pytest.mark.parametrize("name", ["unfinished_speed_bump_20g_lqr.mcap"])
def test_unfinished_sample_reports_with_a_warning(name: str) -> None:
    golden = json.loads((SAMPLES / "golden" / "report.json").read_text())
    (t,) = [t for t in golden["trials"] if t["file"].endswith(name)]
    assert any("unfinished" in w for w in t["warnings"])
    assert t["success"] is False and t["peak_pitch_deg"] is not None


def test_samples_regenerate_byte_for_byte(tmp_path: Any) -> None:
    """The committed samples are what `make_samples.py` writes today, byte for byte."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_samples", SAMPLES / "make_samples.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.trials(tmp_path, jobs=2)
    made = {p.name: p.read_bytes() for p in tmp_path.glob("*.mcap")}
    committed = {p.name: p.read_bytes() for p in SAMPLES.glob("*.mcap")}
    assert sorted(made) == sorted(committed)
    differ = [n for n in made if made[n] != committed[n]]
    assert not differ, f"regenerated samples differ: {differ}"
