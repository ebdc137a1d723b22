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
    assert "--trials" not in r.stderr  # names the folder as it was given, not an option


def test_the_counter_names_trials_and_files_and_the_icon_is_served(tmp_path: Path) -> None:
    for p in sorted(SAMPLES.glob("2026*.mcap"))[:3]:
        shutil.copy(p, tmp_path / p.name)
        shutil.copy(p, tmp_path / ("copy_" + p.name))  # the same trial twice
    c = TestClient(create_app(tmp_path))
    page = c.get("/").text
    assert "<p id=count>3 of 3 trials (6 files: the copies of a trial count once)</p>" in page
    assert "rel=icon" in page
    icon = c.get("/favicon.ico")
    assert icon.status_code == 200 and icon.headers["content-type"].startswith("image/svg+xml")
    assert icon.text.startswith("<svg")


def test_long_names_are_cut_in_the_middle_keeping_their_ends() -> None:
    from web.views import shown_name

    a = "20260101-000000_speed_bump_20g_lqr_t01.mcap"
    b = "20260101-000000_speed_bump_35g_pid_t01.mcap"
    assert shown_name("short.mcap") == "short.mcap"
    sa, sb = shown_name("folder/deeper/" + a), shown_name("folder/deeper/" + b)
    assert sa != sb and len(sa) == 44 and "…" in sa
    assert sa.endswith("20g_lqr_t01.mcap") and sa.startswith("folder/")


def test_a_trial_event_repeating_a_robot_event_is_one_row_naming_both(
    client: TestClient,
) -> None:
    name = "20260101-000000_speed_bump_20g_lqr_t01.mcap"
    events = client.get(f"/api/trials/{name}").json()["events"]
    kinds = [e["kind"] for e in events]
    assert "disturbance" in kinds and "DISTURBANCE" not in kinds
    merged = next(e for e in events if e["kind"] == "disturbance")
    assert merged["source"] == "robot (DISTURBANCE) → trial"
    assert not merged["text"].startswith("robot event")
    assert "BOOT" in kinds  # a robot event of its own stays
    page = client.get(f"/trial/{name}").text
    assert page.count("first contact with the obstacle") == 1


def test_a_waypoint_event_reads_as_words() -> None:
    from web.events import _merged

    raw = [
        {"t_s": 1.0, "source": "trial", "kind": "waypoint_reached", "text": "waypoint_reached: 0"}
    ]
    assert _merged(raw)[0]["text"] == "waypoint 1 reached (index 0)"
    other = [{"t_s": 1.0, "source": "trial", "kind": "note", "text": "waypoint_reached soon"}]
    assert _merged(other)[0]["text"] == "waypoint_reached soon"
