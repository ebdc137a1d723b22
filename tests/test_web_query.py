"""The list's query values are checked (422 naming the accepted ones, listed in OpenAPI),
and twip-web takes its folder as a positional argument too."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from web.app import create_app
from web.cli import parse_args

from .conftest import ROOT, SAMPLES


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> TestClient:
    d = tmp_path_factory.mktemp("trials")
    for p in sorted(SAMPLES.glob("2026*.mcap"))[:6]:
        shutil.copy(p, d / p.name)
    return TestClient(create_app(d))


@pytest.mark.parametrize(
    ("query", "accepted"),
    [
        ("sort=peak_pitch", ["peak", "recovery", "peak_pitch_deg"]),
        ("success=maybe", ["yes", "no"]),
        ("status=bogus", ["finished", "unfinished", "broken"]),
        ("order=up", ["asc", "desc"]),
        ("payload_g=abc", ["pattern"]),
    ],
)
def test_bad_values_are_422_listing_the_accepted_ones(
    client: TestClient, query: str, accepted: list[str]
) -> None:
    for path in ("/api/trials", "/"):
        r = client.get(f"{path}?{query}")
        assert r.status_code == 422, (path, query, r.text[:200])
        for v in accepted:
            assert v in r.text, (query, v, r.text)


def test_sort_takes_the_json_field_names_and_the_form_sends_empty_values(
    client: TestClient,
) -> None:
    by_key = client.get("/api/trials?sort=peak&order=desc").json()
    by_field = client.get("/api/trials?sort=peak_pitch_deg&order=desc").json()
    assert by_key == by_field and by_key["count"] == 6
    peaks = [t["trial"]["peak_pitch_deg"] for t in by_key["trials"]]
    assert [p for p in peaks if p is not None] == sorted(
        (p for p in peaks if p is not None), reverse=True
    )
    by_rec = client.get("/api/trials?sort=recovery_s").json()
    assert by_rec == client.get("/api/trials?sort=recovery").json()
    empty = "scenario=&payload_g=&controller=&success=&status="
    assert client.get("/?" + empty).status_code == 200
    assert client.get("/api/trials?" + empty).json()["count"] == 6
    assert client.get("/api/trials?payload_g=20").json()["count"] >= 1


def test_openapi_lists_the_accepted_values(client: TestClient) -> None:
    params = {
        p["name"]: p
        for p in client.get("/openapi.json").json()["paths"]["/api/trials"]["get"]["parameters"]
    }

    def enum(name: str) -> set[str]:
        schema = params[name]["schema"]
        out: set[str] = set()
        for s in schema.get("anyOf", [schema]):
            out |= set(s.get("enum", []))
        return out

    assert {"yes", "no"} <= enum("success")
    assert {"peak", "recovery", "peak_pitch_deg", "recovery_s", "file"} <= enum("sort")
    assert {"finished", "unfinished", "broken"} <= enum("status")


def test_the_folder_is_a_positional_argument_too(tmp_path: Path) -> None:
    assert parse_args([str(SAMPLES)]).trials == SAMPLES
    assert parse_args(["--trials", str(SAMPLES)]).trials == SAMPLES
    r = subprocess.run(
        [sys.executable, "-m", "web.cli", str(SAMPLES), "--trials", str(tmp_path), "--port", "1"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "two folders" in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "web.cli", str(tmp_path / "nope")],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert r.returncode == 2 and "no such folder" in r.stderr
