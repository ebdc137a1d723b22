"""`twip-sim matrix`: trial files like the recorder's, every topic and metadata record, seeded."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from mcap.reader import make_reader

from recorder import contract

from .conftest import cli


def contents(path: Path) -> tuple[dict[str, list[bytes]], dict[str, dict[str, str]], set[str]]:
    with open(path, "rb") as f:
        r = make_reader(f)
        s = r.get_summary()
        assert s is not None
        names = {s.schemas[c.schema_id].name for c in s.channels.values()}
        msgs: dict[str, list[bytes]] = {}
        for _s, ch, m in r.iter_messages():
            msgs.setdefault(ch.topic, []).append(m.data)
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    return msgs, meta, names


def test_matrix_files_carry_every_topic_and_are_reproducible(
    tmp_path: Path, env: dict[str, str]
) -> None:
    args = [
        "matrix",
        "--trials",
        "1",
        "--seed",
        "9",
        "--scenarios",
        "speed_bump",
        "--payloads",
        "20",
        "--controllers",
        "lqr,pid",
    ]
    for d in ("a", "b"):
        r = subprocess.run(
            [*cli("twip-sim"), *args, "--out", str(tmp_path / d)],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr
    files_a = sorted((tmp_path / "a").glob("*.mcap"))
    files_b = sorted((tmp_path / "b").glob("*.mcap"))
    assert [p.name for p in files_a] == [p.name for p in files_b]
    assert len(files_a) == 2
    for fa, fb in zip(files_a, files_b, strict=True):
        ma, meta_a, names = contents(fa)
        mb, meta_b, _ = contents(fb)
        assert ma == mb and meta_a == meta_b  # same seed: identical data
        for t in (
            contract.TELEMETRY,
            contract.ROBOT_EVENT,
            contract.COMMAND_ACK,
            contract.LINK_STATS,
            contract.CLOCK_SYNC,
            contract.TRIAL_EVENT,
            contract.SIM_TRUTH,
            contract.COMMAND,
        ):
            assert ma[t.name], t.name
            assert t.schema_name in names
        assert set(meta_a) == {"trial", "sim"}
        assert set(contract.TRIAL_KEYS) <= set(meta_a["trial"])
        model = json.loads(meta_a["sim"]["model"])
        assert model["params"]["r"] == 0.021 and "variation" in model
        assert meta_a["sim"]["seed"] == str(model["setup"]["seed"])
        # telemetry as over a 9600 bit/s link, truth at 100 Hz
        tel = [json.loads(d) for d in ma[contract.TELEMETRY.name]]
        truth = [json.loads(d) for d in ma[contract.SIM_TRUTH.name]]
        span = (tel[-1]["t_robot_ms"] - tel[0]["t_robot_ms"]) / 1000
        assert 23 <= len(tel) / span <= 26
        assert 99 <= len(truth) / (truth[-1]["t_s"] - truth[0]["t_s"]) <= 101
        kinds = [json.loads(d)["kind"] for d in ma[contract.TRIAL_EVENT.name]]
        assert kinds[0] == "start" and kinds[-1] == "end" and "disturbance" in kinds
    # different seeds differ
    r = subprocess.run(
        [*cli("twip-sim"), *args[:4], "10", *args[5:], "--out", str(tmp_path / "c")],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 0
    mc, _, _ = contents(sorted((tmp_path / "c").glob("*.mcap"))[0])
    assert mc[contract.TELEMETRY.name] != contents(files_a[0])[0][contract.TELEMETRY.name]
