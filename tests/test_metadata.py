"""The typed metadata records: one codec writes and parses each, numbers as numbers."""

from __future__ import annotations

import math
import uuid
from pathlib import Path

from analysis import load_trial
from recorder import contract
from recorder.metadata import ArenaMeta, PlanMeta, TrialMeta, TrialMetadata, number

from .conftest import SAMPLES


def test_trial_record_round_trips_with_numbers_as_numbers() -> None:
    m = TrialMeta(scenario="seesaw", payload_g=35, controller="pid", trial_index=4, notes="x")
    rec = m.to_record()
    assert set(rec) == set(contract.TRIAL_KEYS)
    assert rec["payload_g"] == "35" and rec["trial_index"] == "4"
    back = TrialMeta.from_record(rec)
    assert back == m and isinstance(back.payload_g, int)
    assert TrialMeta.from_record({**rec, "payload_g": "12.5"}).payload_g == 12.5


def test_unreadable_numbers_become_none_never_nan() -> None:
    for bad in ("", "abc", "nan", "inf", "-inf"):
        assert number(bad) is None
    assert TrialMeta.from_record({"payload_g": "nan"}).payload_g is None
    assert number("1e3") == 1000 and isinstance(number("1e3"), int)
    assert math.isclose(number("0.1") or 0, 0.1)


def test_plan_and_arena_codecs_use_the_contract_keys() -> None:
    plan = PlanMeta(((110.0, 70.0), (190.0, 190.0)), (40.0, 200.0), "nav")
    rec = plan.to_record()
    assert set(contract.PLAN_KEYS) <= set(rec)
    assert PlanMeta.from_record(rec) == plan
    assert plan.polyline_cm == [(40.0, 200.0), (110.0, 70.0), (190.0, 190.0)]
    arena = ArenaMeta(244.0, 244.0, 11.0, 0, ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)))
    arec = arena.to_record()
    assert set(arec) <= set(contract.ARENA_KEYS)
    assert ArenaMeta.from_record(arec) == arena


def test_damaged_plan_and_arena_are_named_not_raised() -> None:
    p = PlanMeta.from_record({"waypoints_cm": "[[1, 2], oops", "start_cm": "null"})
    assert p.waypoints_cm == () and "not valid JSON" in p.problems[0]
    a = ArenaMeta.from_record({"homography": "[[1, 2]]", "marker_size_cm": "x"})
    assert a.homography is None and a.marker_size_cm is None and a.problems


def test_a_sample_trial_parses_to_typed_metadata() -> None:
    path = next(p for p in sorted(SAMPLES.glob("*speed_bump_20g_lqr*.mcap")))
    meta = load_trial(path).meta
    assert isinstance(meta, TrialMetadata)
    assert meta.trial.scenario == "speed_bump" and meta.trial.payload_g == 20
    assert meta.sim is not None and set(contract.SIM_KEYS) <= set(meta.sim)


def test_trial_id_and_campaign_round_trip() -> None:
    m = TrialMeta(scenario="flat", trial_id="0f8d7e0c-1111-4222-8333-444455556666", campaign="c1")
    rec = m.to_record()
    assert rec["trial_id"] == m.trial_id and rec["campaign"] == "c1"
    assert {"trial_id", "campaign"} <= set(contract.TRIAL_KEYS)
    back = TrialMeta.from_record(rec)
    assert back == m and back.extra == {}
    old = TrialMeta.from_record({"scenario": "flat"})  # a file from before trial_id
    assert old.trial_id == "" and old.campaign == ""


def test_batch_trial_ids_are_uuid5_of_the_spec(tmp_path: Path, small_trial: Path) -> None:
    from mcap.reader import make_reader

    from sim.batch import matrix_specs, spec_trial_id

    (spec,) = matrix_specs(tmp_path, 1, 7, ["speed_bump"], [20.0], ["lqr"])
    tid = spec_trial_id(spec)
    u = uuid.UUID(tid)
    assert u.version == 5 and tid == spec_trial_id(spec)
    with small_trial.open("rb") as f:
        (meta,) = [m.metadata for m in make_reader(f).iter_metadata() if m.name == "trial"]
    assert meta["trial_id"] == tid and meta["campaign"] == ""
    specs = matrix_specs(tmp_path, 2, 7, ["speed_bump"], [20.0], ["lqr", "pid"])
    assert len({spec_trial_id(s) for s in specs}) == 4
    (other_seed,) = matrix_specs(tmp_path, 1, 8, ["speed_bump"], [20.0], ["lqr"])
    assert spec_trial_id(other_seed) != tid


def test_each_live_recording_gets_a_fresh_uuid4(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    from recorder.session import RecordOptions, record

    ids = []
    for _ in range(2):
        res = record(RecordOptions(port="sim", out=tmp_path, duration=0.6, status=False))
        with res.path.open("rb") as f:
            (meta,) = [m.metadata for m in make_reader(f).iter_metadata() if m.name == "trial"]
        assert meta["trial_id"] == res.trial_id and uuid.UUID(res.trial_id).version == 4
        ids.append(res.trial_id)
    assert ids[0] != ids[1]
