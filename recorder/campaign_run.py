"""Running a campaign: one `record()` per trial, progress saved after each.

With `--port sim` the campaign runs unattended: the trials follow each other,
each with the simulated robot's seed derived from the campaign seed and the
trial number. The first Ctrl-C stops the campaign after the running trial;
a second one ends that trial too (it is then redone on resume).

With a robot the operator is asked before every trial (`recorder.campaign_prompt`:
`prompt_text`, `decide`): Enter starts it, `r` redoes the last trial, `s`
skips, `q` stops. A trial ends by its duration, by Enter or by Ctrl-C (the
trial, not the campaign; SIGTERM ends both). Keys are read as lines from stdin.
"""

from __future__ import annotations

import os
import select
import signal
import sys
import threading
import time
import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from types import FrameType
from typing import IO, Any

from recorder import contract
from recorder.campaign import STATE_FILE, CampaignState, Condition, Plan, TrialEntry
from recorder.campaign_prompt import apply, decide, prompt_text
from recorder.errors import ConfigError
from recorder.session import RecordOptions, RecordResult, record


class LineReader:
    """Lines from a file descriptor, with a timeout (select), never blocking a trial."""

    def __init__(self, fd: int) -> None:
        self.fd, self.buf, self.eof = fd, b"", False

    def readline(self, timeout: float | None = None) -> str | None:
        """A line without its newline; None on timeout; EOFError at end of input."""
        end = None if timeout is None else time.monotonic() + timeout
        while b"\n" not in self.buf and b"\r" not in self.buf:
            if self.eof:
                raise EOFError
            wait = 0.2 if end is None else max(0.0, min(0.2, end - time.monotonic()))
            ready, _, _ = select.select([self.fd], [], [], wait)
            if ready:
                chunk = os.read(self.fd, 1024)
                self.buf += chunk
                self.eof = not chunk
            elif end is not None and time.monotonic() >= end:
                return None
        i = min(p for p in (self.buf.find(b"\n"), self.buf.find(b"\r")) if p >= 0)
        line, self.buf = self.buf[:i], self.buf[i + 1 :]
        return line.decode(errors="replace")


@dataclass
class Outcome:
    code: int = 0  # 0 done or stopped by q, 1 a trial failed, 130 Ctrl-C
    message: str = ""


class CampaignRunner:
    """One campaign in one folder: `run()` records every open trial."""

    def __init__(
        self,
        plan: Plan,
        base: RecordOptions,
        out: Path,
        unattended: bool,
        log: IO[str] = sys.stderr,
        stdin_fd: int | None = None,
    ) -> None:
        self.plan, self.base, self.out, self.unattended, self.log = plan, base, out, unattended, log
        self.state_path = out / STATE_FILE
        self.stdin_fd = stdin_fd
        self.stop_campaign = threading.Event()
        for c in plan.conditions:
            if plan.mission_path(c) is not None and base.camera == "none" and not unattended:
                raise ConfigError(
                    f"{plan.path}: condition {plan.conditions.index(c) + 1}.mission needs "
                    "a camera: give --camera"
                )

    def say(self, text: str, end: str = "\n") -> None:
        print(text, end=end, file=self.log, flush=True)

    def open_state(self) -> CampaignState:
        if self.state_path.exists():
            state = CampaignState.load(self.state_path)
            if not state.matches(self.plan):
                raise ConfigError(
                    f"{self.state_path}: holds campaign {state.name!r} with other conditions, "
                    f"order or trials than {self.plan.path}; use another --out"
                )
            for t in state.resume():
                self.say(f"twip-record: trial {t.n} was interrupted; it is recorded again")
            state.save(self.state_path)
            done = state.count("done")
            self.say(f"twip-record: resuming {state.name}: {done}/{len(state.trials)} done")
            return state
        self.out.mkdir(parents=True, exist_ok=True)
        state = CampaignState.new(self.plan)
        state.save(self.state_path)
        return state

    def run(self) -> int:
        state = self.open_state()
        res = self._unattended(state) if self.unattended else self._operator(state)
        total, done = len(state.trials), state.count("done")
        skipped, left = state.count("skipped"), sum(t.open for t in state.trials)
        self.say(
            f"twip-record: campaign {state.name}: {done} done, {skipped} skipped, {left} to go "
            f"of {total}; progress in {self.state_path}"
            + (" (the same command resumes)" if left else "")
        )
        if res.message:
            self.say(f"twip-record: {res.message}")
        return res.code

    # ------------------------------------------------------------ unattended

    def _unattended(self, state: CampaignState) -> Outcome:
        abort = threading.Event()

        def on_signal(_signum: int, _frame: FrameType | None) -> None:
            if self.stop_campaign.is_set():
                abort.set()
                return
            self.stop_campaign.set()
            self.say("\ntwip-record: stopping after this trial (Ctrl-C again ends it now)")

        old = _handlers(on_signal)
        try:
            while (entry := state.next_open()) is not None and not self.stop_campaign.is_set():
                res = self._trial(state, entry, abort)
                if res is None:
                    return Outcome(1, "the trial received no telemetry: the campaign stopped")
                if abort.is_set():
                    entry.discard("interrupted by Ctrl-C", self._exists(entry))
                    state.save(self.state_path)
                    return Outcome(130, f"trial {entry.n} was ended early and will be redone")
        finally:
            _restore(old)
        return Outcome(130 if self.stop_campaign.is_set() and state.next_open() else 0)

    # ------------------------------------------------------------ the operator

    def _operator(self, state: CampaignState) -> Outcome:
        self.reader = LineReader(sys.stdin.fileno() if self.stdin_fd is None else self.stdin_fd)
        while (entry := state.next_open()) is not None:
            if self.stop_campaign.is_set():
                return Outcome(130, "stopped by SIGTERM")
            redo_ok = state.last_done() is not None
            self.say(prompt_text(state, entry, redo_ok), end="")
            try:
                line = self.reader.readline()
            except EOFError:
                line = None
            except KeyboardInterrupt:
                self.say("")
                return Outcome(130, "stopped by Ctrl-C")
            d = decide(line, redo_ok)
            if d.action == "again":
                self.say(f"twip-record: {d.message}")
                continue
            if d.action == "quit":
                return Outcome(
                    0, f"stopped by the operator{f' ({d.message})' if d.message else ''}"
                )
            target = apply(state, entry, d)
            state.save(self.state_path)
            if target is None:
                self.say(f"twip-record: trial {entry.n} skipped")
                continue
            stop = threading.Event()
            old = _handlers(_setter(stop), _setter(stop, self.stop_campaign))
            watching = threading.Event()
            keys = threading.Thread(target=self._watch_keys, args=(stop, watching), daemon=True)
            keys.start()
            try:
                self.say("twip-record: recording; Enter or Ctrl-C ends the trial")
                res = self._trial(state, target, stop)
            finally:
                watching.set()
                keys.join()
                _restore(old)
            if res is None:
                self.say("twip-record: that trial does not count; it comes back next")
        return Outcome()

    def _watch_keys(self, stop: threading.Event, done: threading.Event) -> None:
        while not done.is_set() and not stop.is_set():
            try:
                if self.reader.readline(0.1) is not None:
                    stop.set()
            except EOFError:
                return

    # ------------------------------------------------------------ one trial

    def options(self, state: CampaignState, entry: TrialEntry) -> RecordOptions:
        c = self.plan.conditions[entry.condition]
        mission = self.plan.mission_path(c)
        camera = self.base.camera
        if self.unattended and camera == "none" and (mission or c.scenario == "navigation"):
            camera = "sim"  # the simulated camera lets the CCU drive the mission
        stamp = time.strftime("%Y%m%d-%H%M%S")
        name = contract.trial_file_name(stamp, c.scenario, c.payload_g, c.controller, entry.repeat)
        while (self.out / name).exists():  # a redo within the same second
            time.sleep(0.2)
            stamp = time.strftime("%Y%m%d-%H%M%S")
            name = contract.trial_file_name(
                stamp, c.scenario, c.payload_g, c.controller, entry.repeat
            )
        return replace(
            self.base,
            out=self.out,
            file=self.out / name,
            scenario=c.scenario,
            payload_g=c.payload_g,
            payload_side=c.payload_side,
            controller=c.controller,
            mission=mission,
            camera=camera,
            duration=c.duration_s if c.duration_s is not None else self.base.duration,
            note=_join(c.note, self.base.note),
            trial=entry.repeat,
            trial_id=str(uuid.uuid4()),
            campaign=state.name,
            seed=self.plan.sim_seed(entry.n) if self.unattended else self.base.seed,
        )

    def _exists(self, entry: TrialEntry) -> bool:
        return entry.file is not None and (self.out / entry.file).exists()

    def _trial(
        self, state: CampaignState, entry: TrialEntry, stop: threading.Event
    ) -> RecordResult | None:
        """Record `entry`; None when it does not count (no telemetry)."""
        opts = self.options(state, entry)
        assert opts.file is not None
        entry.file, entry.trial_id = opts.file.name, opts.trial_id
        state.save(self.state_path)  # a crash from here on leaves the trial marked to redo
        c: Condition = self.plan.conditions[entry.condition]
        self.say(
            f"twip-record: trial {entry.n}/{len(state.trials)}: condition "
            f"{entry.condition + 1} ({c.label()}), repeat {entry.repeat}"
        )
        try:
            res = record(opts, stop, self.log)
        except BaseException:
            entry.discard("the recording failed", self._exists(entry))
            state.save(self.state_path)
            raise
        self.say(f"{res.path}  [{res.status}] {res.reason}; {res.telemetry} telemetry frames")
        if res.telemetry == 0:
            entry.discard("no telemetry received", self._exists(entry))
            state.save(self.state_path)
            self.say(f"twip-record: {res.path}: {no_telemetry_hint(opts)}")
            return None
        entry.status = "done"
        state.save(self.state_path)
        return res


def no_telemetry_hint(opts: RecordOptions) -> str:
    return (
        f"no telemetry received from {opts.port}: check the port, --baud ({opts.baud}) "
        f"and --format ({opts.fmt})"
    )


def _setter(*events: threading.Event) -> _Handler:
    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        for ev in events:
            ev.set()

    return on_signal


def _join(a: str, b: str) -> str:
    return "; ".join(x for x in (a, b) if x)


_Handler = Any


def _handlers(on_int: _Handler, on_term: _Handler = None) -> tuple[_Handler, _Handler]:
    """Install SIGINT (and SIGTERM, the same unless given) handlers; the old ones back."""
    old_int = signal.signal(signal.SIGINT, on_int)
    return old_int, signal.signal(signal.SIGTERM, on_term or on_int)


def _restore(old: tuple[_Handler, _Handler]) -> None:
    signal.signal(signal.SIGINT, old[0])
    signal.signal(signal.SIGTERM, old[1])
