"""Campaigns: the plan checked before anything runs, the run order, the operator's
prompt, campaign.json, and whole campaigns through the real `twip-record`."""

from __future__ import annotations

import json
import os
import pty
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from recorder.campaign import STATE_FILE, CampaignState, load_plan
from recorder.campaign_prompt import apply, decide, prompt_text
from recorder.errors import ConfigError

from .conftest import ROOT, cli

SAMPLE_PLAN = ROOT / "docs" / "campaigns" / "bump-lqr-vs-pid.toml"


def plan_text(trials: int, duration: float, controllers: tuple[str, ...], **extra: Any) -> str:
    head = f'[campaign]\nname = "test-campaign"\ntrials_per_condition = {trials}\nseed = 4\n'
    head += "".join(f"{k} = {json.dumps(v)}\n" for k, v in extra.items())
    for c in controllers:
        head += (
            f'\n[[condition]]\nscenario = "flat"\npayload_g = 0\ncontroller = "{c}"\n'
            f'duration_s = {duration}\nnote = "from the plan, {c}"\n'
        )
    return head


def write_plan(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "plan.toml"
    p.write_text(text)
    return p


def trial_meta(path: Path) -> dict[str, str]:
    with path.open("rb") as f:
        for m in make_reader(f).iter_metadata():
            if m.name == "trial":
                return dict(m.metadata)
    raise AssertionError(f"{path}: no trial metadata")


def state(out: Path) -> dict[str, Any]:
    d: dict[str, Any] = json.loads((out / STATE_FILE).read_text())
    return d


def wait_until(pred: Any, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


# ------------------------------------------------------------------ the plan


def test_the_sample_plan_loads_and_orders_its_trials() -> None:
    plan = load_plan(SAMPLE_PLAN)
    assert plan.name == "bump-lqr-vs-pid" and plan.trials_per_condition == 10
    assert [c.controller for c in plan.conditions] == ["lqr", "pid"]
    order = plan.run_order()
    assert order[:4] == [(0, 1), (1, 1), (0, 2), (1, 2)]  # interleaved: round-robin
    assert sorted(order) == [(c, r) for c in (0, 1) for r in range(1, 11)]


def test_blocked_and_random_orders(tmp_path: Path) -> None:
    blocked = load_plan(write_plan(tmp_path, plan_text(3, 2, ("lqr", "pid"), order="blocked")))
    assert blocked.run_order() == [(0, 1), (0, 2), (0, 3), (1, 1), (1, 2), (1, 3)]
    rnd = load_plan(write_plan(tmp_path, plan_text(10, 2, ("lqr", "pid"), order="random")))
    o = rnd.run_order()
    assert sorted(o) == [(c, r) for c in (0, 1) for r in range(1, 11)]
    assert o == rnd.run_order()  # the same seed, the same order
    assert o != [(c, r) for r in range(1, 11) for c in (0, 1)]
    other = load_plan(
        write_plan(tmp_path, plan_text(10, 2, ("lqr", "pid"), order="random").replace("4", "5"))
    )
    assert other.run_order() != o
    assert rnd.sim_seed(1) != rnd.sim_seed(2) and rnd.sim_seed(1) == rnd.sim_seed(1)


@pytest.mark.parametrize(
    ("edit", "names"),
    [
        (lambda t: t + "\ncolour = 1\n", "colour"),
        (lambda t: t.replace('controller = "lqr"\n', 'controller = "lqr"\ncolour = 1\n'), "colour"),
        (lambda t: t.replace("trials_per_condition = 3", "trials_per_condition = 0"), "trials_"),
        (lambda t: t.replace("seed = 4", 'seed = 4\norder = "zigzag"'), "campaign.order"),
        (
            lambda t: t.replace('payload_g = 0\ncontroller = "pid"', 'controller = "pid"'),
            "payload_g",
        ),
        (lambda t: t.replace("payload_g = 0", "payload_g = -20", 1), "condition 1.payload_g"),
        (lambda t: t.replace("payload_g = 0", "payload_g = nan", 1), "condition 1.payload_g"),
        (lambda t: t.replace("duration_s = 3", "duration_s = 0", 1), "condition 1.duration_s"),
        (
            lambda t: t.replace('controller = "pid"', 'controller = "lqr"'),
            "the same labels as condition 1",
        ),
        (
            lambda t: t.replace('note = "from', 'mission = "nope.toml"\nnote = "from', 1),
            "nope.toml",
        ),
        (lambda t: t.replace('name = "test-campaign"\n', ""), "'name'"),
        (lambda t: t + "\n[[condition\n", "not a TOML plan"),
    ],
)
def test_a_bad_plan_is_refused_naming_the_file_and_key(
    tmp_path: Path, edit: Any, names: str
) -> None:
    p = write_plan(tmp_path, edit(plan_text(3, 3, ("lqr", "pid"))))
    with pytest.raises(ConfigError) as e:
        load_plan(p)
    assert str(p) in str(e.value) and names in str(e.value), str(e.value)


def test_a_bad_plan_through_the_cli_is_one_line_exit_2_and_nothing_recorded(
    tmp_path: Path, env: dict[str, str]
) -> None:
    p = write_plan(tmp_path, plan_text(2, 2, ("lqr",)).replace("payload_g = 0", "payload_g = -5"))
    out = tmp_path / "out"
    args = [*cli("twip-record"), "--campaign", str(p), "--port", "sim", "--out", str(out)]
    r = subprocess.run(args, capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == [
        f"twip-record: {p}: condition 1.payload_g must be >= 0, not -5"
    ]
    assert not out.exists()
    label = [*args[:-2], "--out", str(out), "--controller", "pid"]
    r = subprocess.run(label, capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2 and "--controller" in r.stderr and not out.exists()


# ------------------------------------------------------------------ state and prompt


def test_the_prompt_is_a_state_machine(tmp_path: Path) -> None:
    plan = load_plan(write_plan(tmp_path, plan_text(10, 3, ("lqr", "pid"))))
    st = CampaignState.new(plan)
    first = st.trials[0]
    text = prompt_text(st, st.trials[6], redo_possible=False)
    assert text.startswith("trial 7/20: condition 1 (flat, 0 g, lqr), repeat 4/10")
    assert "set up: scenario flat; controller lqr; no payload; 3 s" in text
    assert "r: redo" not in text and "Enter: start" in text
    assert decide("", False).action == "start" and decide("\r", False).action == "start"
    assert decide(" Q ", False).action == "quit" and decide(None, False).action == "quit"
    assert decide("s", True).action == "skip"
    assert decide("r", False).action == "again"  # nothing to redo yet
    assert decide("x", True).action == "again" and "unknown key" in decide("x", True).message
    assert apply(st, first, decide("", False)) is first
    first.file, first.trial_id, first.status = "a.mcap", "id-a", "done"
    second = st.next_open()
    assert second is not None and second.n == 2
    assert "r: redo the last trial" in prompt_text(st, second, redo_possible=True)
    assert apply(st, second, decide("s", True)) is None and second.status == "skipped"
    third = st.next_open()
    assert third is not None
    again = apply(st, third, decide("r", True))
    assert again is first and first.status == "redo" and first.file is None
    assert first.discarded == [
        {"file": "a.mcap", "trial_id": "id-a", "reason": "redone by the operator"}
    ]
    assert st.next_open() is first  # the redo comes first
    assert "(again)" in prompt_text(st, first, True)


def test_campaign_json_is_written_atomically_and_resumes(tmp_path: Path) -> None:
    plan = load_plan(write_plan(tmp_path, plan_text(2, 3, ("lqr", "pid"), order="blocked")))
    st = CampaignState.new(plan)
    st.trials[0].status, st.trials[0].file, st.trials[0].trial_id = "done", "x.mcap", "u1"
    st.trials[1].file, st.trials[1].trial_id = "partial.mcap", "u2"  # a crash mid-trial
    path = tmp_path / STATE_FILE
    st.save(path)
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []
    d = json.loads(path.read_text())
    assert d["version"] == 1 and d["order"] == "blocked" and d["seed"] == 4
    assert d["conditions"][1]["controller"] == "pid" and d["conditions"][1]["planned"] == 2
    assert d["conditions"][0]["payload_g"] == 0
    assert [(t["n"], t["condition"], t["repeat"]) for t in d["trials"]] == [
        (1, 0, 1),
        (2, 0, 2),
        (3, 1, 1),
        (4, 1, 2),
    ]
    back = CampaignState.load(path)
    assert back.matches(plan)
    redo = back.resume()
    assert [t.n for t in redo] == [2] and back.trials[1].status == "redo"
    assert back.trials[1].discarded[0]["file"] == "partial.mcap"
    assert back.trials[0].status == "done"  # a finished trial is never redone
    other = load_plan(write_plan(tmp_path, plan_text(3, 3, ("lqr", "pid"), order="blocked")))
    assert not back.matches(other)


# ------------------------------------------------------------------ through the real CLI


def run_cli(args: list[str], env: dict[str, str], **kw: Any) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*cli("twip-record"), *args], env=env, text=True, stderr=subprocess.PIPE, **kw
    )


def test_sim_campaign_interrupted_and_resumed_leaves_six_trials(
    tmp_path: Path, env: dict[str, str]
) -> None:
    """The issue's done-when: 2 conditions x 3 trials, SIGINT after the first, resumed."""
    plan = write_plan(tmp_path, plan_text(3, 3, ("lqr", "pid")))
    out = tmp_path / "trials"
    args = ["--campaign", str(plan), "--port", "sim", "--out", str(out), "--quiet"]
    p = run_cli(args, env, stdout=subprocess.DEVNULL)
    try:
        wait_until(
            lambda: (out / STATE_FILE).exists() and state(out)["trials"][0]["status"] == "done",
            240,
            "the first trial",
        )
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=240)
    finally:
        p.kill()
    assert p.returncode == 130, err
    assert "stopping after this trial" in err and "Traceback" not in err
    first = state(out)
    done_first = sum(t["status"] == "done" for t in first["trials"])
    assert 1 <= done_first < 6
    r = subprocess.run(
        [*cli("twip-record"), *args], env=env, text=True, capture_output=True, timeout=400
    )
    assert r.returncode == 0, r.stderr
    assert f"resuming test-campaign: {done_first}/6 done" in r.stderr
    files = sorted(out.glob("*.mcap"))
    assert len(files) == 6
    d = state(out)
    assert [t["status"] for t in d["trials"]] == ["done"] * 6
    assert sorted(t["file"] for t in d["trials"]) == [f.name for f in files]
    assert all(t["discarded"] == [] for t in d["trials"])
    metas = {f.name: trial_meta(f) for f in files}
    assert len({m["trial_id"] for m in metas.values()}) == 6
    for t in d["trials"]:
        m = metas[t["file"]]
        c = d["conditions"][t["condition"]]
        assert m["trial_id"] == t["trial_id"] and re.fullmatch(r"[0-9a-f-]{36}", m["trial_id"])
        assert m["campaign"] == "test-campaign"
        assert (m["scenario"], m["payload_g"], m["controller"]) == ("flat", "0", c["controller"])
        assert m["notes"] == f"from the plan, {c['controller']}"
        assert m["trial_index"] == str(t["repeat"])
    again = subprocess.run(
        [*cli("twip-record"), *args], env=env, text=True, capture_output=True, timeout=120
    )
    assert again.returncode == 0 and "6 done, 0 skipped, 0 to go of 6" in again.stderr
    assert len(list(out.glob("*.mcap"))) == 6  # a finished campaign records nothing more
    rep = subprocess.run(
        [*cli("twip-report"), str(out), "--json", "-"],
        env=env, text=True, capture_output=True, timeout=120,
    )  # fmt: skip
    report = json.loads(rep.stdout)
    assert len(report["trials"]) == 6 and not report["errors"]
    assert sorted((c["controller"], c["n"], c["planned"]) for c in report["conditions"]) == [
        ("lqr", 3, 3),
        ("pid", 3, 3),
    ]
    (cmp,) = report["comparisons"]  # flat trials have no recovery: no power, and why
    assert "n_per_group_for_80pct_power" in cmp
    assert cmp["n_per_group_for_80pct_power"] is not None or cmp["power_reason"]
    plan.write_text(plan_text(4, 3, ("lqr", "pid")))
    other = subprocess.run(
        [*cli("twip-record"), *args], env=env, text=True, capture_output=True, timeout=120
    )
    assert other.returncode == 2 and len(other.stderr.strip().splitlines()) == 1
    assert str(out / STATE_FILE) in other.stderr and "use another --out" in other.stderr
    for c in ("lqr", "pid"):
        assert sorted(m["trial_index"] for m in metas.values() if m["controller"] == c) == [
            "1",
            "2",
            "3",
        ]


def test_a_trial_killed_mid_way_is_redone_and_its_file_kept_but_not_counted(
    tmp_path: Path, env: dict[str, str]
) -> None:
    plan = write_plan(tmp_path, plan_text(2, 4, ("lqr",)))
    out = tmp_path / "trials"
    args = ["--campaign", str(plan), "--port", "sim", "--out", str(out), "--quiet"]
    p = run_cli(args, env, stdout=subprocess.DEVNULL)

    def recording() -> bool:
        if not (out / STATE_FILE).exists():
            return False
        f = state(out)["trials"][0]["file"]
        return f is not None and (out / f).exists() and (out / f).stat().st_size > 2000

    try:
        wait_until(recording, 240, "the first trial's file")
        partial = state(out)["trials"][0]["file"]
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=60)
    finally:
        p.kill()
    r = subprocess.run(
        [*cli("twip-record"), *args], env=env, text=True, capture_output=True, timeout=400
    )
    assert r.returncode == 0, r.stderr
    assert "trial 1 was interrupted; it is recorded again" in r.stderr
    d = state(out)
    assert [t["status"] for t in d["trials"]] == ["done", "done"]
    assert d["trials"][0]["discarded"][0]["file"] == partial
    assert "interrupted" in d["trials"][0]["discarded"][0]["reason"]
    counted = {t["file"] for t in d["trials"]}
    assert partial not in counted and (out / partial).exists()
    assert sorted(f.name for f in out.glob("*.mcap")) == sorted(counted | {partial})


class Output:
    """A child's stderr, read as it comes (prompts end without a newline)."""

    def __init__(self, stream: Any) -> None:
        self.text, self.fd = "", stream.fileno()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        while chunk := os.read(self.fd, 4096):
            self.text += chunk.decode(errors="replace")

    def wait(self, needle: str, count: int = 1, timeout: float = 120) -> None:
        wait_until(lambda: self.text.count(needle) >= count, timeout, f"{needle!r}\n{self.text}")


def test_operator_campaign_driven_through_a_real_pty(tmp_path: Path, env: dict[str, str]) -> None:
    """A robot on a pty (twip-sim serve), the operator's keys on a pty as stdin."""
    serve = subprocess.Popen(
        [*cli("twip-sim"), "serve", "--scenario", "flat"],
        env=env,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )
    master, slave = pty.openpty()
    rec: subprocess.Popen[str] | None = None
    try:
        assert serve.stdout is not None
        line = serve.stdout.readline()
        m = re.search(r"robot on (\S+)", line)
        assert m, line
        port = m.group(1)
        plan = write_plan(tmp_path, plan_text(3, 60, ("lqr",)))
        out = tmp_path / "trials"
        rec = run_cli(
            ["--campaign", str(plan), "--port", port, "--out", str(out), "--quiet"],
            env,
            stdin=slave,
            stdout=subprocess.DEVNULL,
        )
        o = Output(rec.stderr)
        key = lambda s: os.write(master, s.encode())  # noqa: E731
        o.wait("trial 1/3: condition 1 (flat, 0 g, lqr), repeat 1/3")
        o.wait("q: stop > ")
        assert "r: redo" not in o.text
        key("\n")  # start
        o.wait("Enter or Ctrl-C ends the trial")
        time.sleep(2.0)
        key("\n")  # end the trial by a key, not by its 60 s
        o.wait("stopped by the operator before the set duration")
        o.wait("trial 2/3: condition 1 (flat, 0 g, lqr), repeat 2/3\n")
        o.wait("q: stop > ", 2)
        key("r\n")  # redo trial 1
        o.wait("Enter or Ctrl-C ends the trial", 2)
        time.sleep(2.0)
        rec.send_signal(signal.SIGINT)  # Ctrl-C ends the trial, not the campaign
        o.wait("stopped by the operator before the set duration", 2)
        o.wait("q: stop > ", 3)
        key("s\n")
        o.wait("trial 2 skipped")
        o.wait("trial 3/3", 1)
        o.wait("q: stop > ", 4)
        key("x\n")
        o.wait("unknown key 'x'")
        o.wait("q: stop > ", 5)
        key("q\n")
        assert rec.wait(timeout=60) == 0, o.text
        o.thread.join(30)
    finally:
        if rec is not None:
            rec.kill()
            rec.wait(timeout=30)
            if rec.stderr is not None:
                rec.stderr.close()
        serve.send_signal(signal.SIGINT)
        try:
            serve.wait(timeout=30)
        except subprocess.TimeoutExpired:
            serve.kill()
            serve.wait(timeout=30)
        if serve.stdout is not None:
            serve.stdout.close()
        os.close(master)
        os.close(slave)
    assert "Traceback" not in o.text
    d = state(out)
    assert [t["status"] for t in d["trials"]] == ["done", "skipped", "pending"]
    t1 = d["trials"][0]
    assert [x["reason"] for x in t1["discarded"]] == ["redone by the operator"]
    files = sorted(f.name for f in out.glob("*.mcap"))
    assert files == sorted([t1["file"], t1["discarded"][0]["file"]])
    meta = trial_meta(out / t1["file"])
    assert meta["trial_id"] == t1["trial_id"] and meta["campaign"] == "test-campaign"
    assert "1 done, 1 skipped, 1 to go of 3" in o.text


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))


def test_reports_skip_the_partial_files_of_redone_trials(tmp_path: Path) -> None:
    """A trial interrupted and redone leaves its partial file; reports do not count it."""
    import shutil

    from analysis.trials import expand
    from recorder.campaign import STATE_VERSION

    samples = sorted((ROOT / "sample_logs").glob("2026*_speed_bump_20g_lqr_t0*.mcap"))[:2]
    kept, partial = tmp_path / "kept.mcap", tmp_path / "partial.mcap"
    shutil.copy(samples[0], kept)
    shutil.copy(samples[1], partial)
    state = {
        "version": STATE_VERSION, "name": "c", "plan": "p.toml", "order": "blocked",
        "seed": 1, "trials_per_condition": 1, "conditions": [],
        "trials": [{
            "n": 1, "condition": 0, "repeat": 0, "status": "done", "file": "kept.mcap",
            "trial_id": "x",
            "discarded": [{"file": "partial.mcap", "trial_id": "y", "reason": "interrupted"}],
        }],
    }  # fmt: skip
    (tmp_path / "campaign.json").write_text(json.dumps(state))
    assert expand([tmp_path]) == [kept]
    assert expand([partial]) == [partial]  # named explicitly, it is still read
    from web.cache import TrialCache

    assert [rel for rel, _, _ in TrialCache(tmp_path).files()] == ["kept.mcap"]
