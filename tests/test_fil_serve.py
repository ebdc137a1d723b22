"""`twip-sim serve` tells the twip-record command whose labels match what it runs, and its
last line gives the time served and the last recording's length (the Python model here: the
same code path serves --firmware; tests/test_fil.py covers that one with the real sketch)."""

from __future__ import annotations

import re
import shlex
import subprocess
import time
from pathlib import Path

from mcap.reader import make_reader

from .conftest import cli
from .test_e2e_record import start_sim
from .test_sim_serve import stop


def test_serve_prints_the_record_command_with_its_labels_and_the_recordings_length(
    tmp_path: Path, env: dict[str, str]
) -> None:
    sim, port = start_sim(
        tmp_path, env, "--tcp", "0", "--scenario", "seesaw", "--payload-g", "35",
        "--payload-side", "left", "--controller", "pid", "--baud", "115200",
    )  # fmt: skip
    try:
        assert sim.stderr is not None
        lines = []
        while not (lines and "record it with: " in lines[-1]):
            line = sim.stderr.readline()
            assert line, "".join(lines)
            lines.append(line)
        cmd = shlex.split(lines[-1].split("record it with: ", 1)[1])
        assert cmd == [
            "twip-record", "--port", port, "--scenario", "seesaw", "--payload-g", "35",
            "--payload-side", "left", "--controller", "pid", "--baud", "115200",
        ], cmd  # fmt: skip
        r = subprocess.run(
            [*cli(cmd[0]), *cmd[1:], "--out", str(tmp_path / "t"), "--duration", "4", "--quiet"],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr
        time.sleep(3.0)  # idle after the recorder left: not the recording's time
    finally:
        err = stop(sim)
    (path,) = (tmp_path / "t").glob("*.mcap")
    assert path.name.endswith("_seesaw_35g_pid_t01.mcap"), path.name
    with open(path, "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    assert (meta["trial"]["payload_side"], meta["trial"]["controller"]) == ("left", "pid")
    last = err.strip().splitlines()[-1]
    m = re.search(r"0 reboots, 1 recordings \(the last (\d+\.\d) s .*, (\d+\.\d) s served;", last)
    assert m, last
    rec_s, served = float(m.group(1)), float(m.group(2))
    assert 3.9 <= rec_s < 5.5 and served >= rec_s + 2.5, last
