"""Simulated trials in batch, faster than real time, written as recorder trial files.

Each trial runs the simulated firmware and feeds its bytes, with simulated
receive times (UART completion + Bluetooth latency), through the recorder's
own `TrialRecorder`: the files are those `twip-record` would have written
had it listened to this robot over a 9600 bit/s link, plus `/sim/truth`.
Host times start at a fixed epoch, so the same seed gives identical files.
"""

from __future__ import annotations

import itertools
import os
import sys
import time
import uuid
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recorder import contract
from recorder.core import TrialRecorder
from recorder.metadata import TrialMeta
from recorder.protocol import Decoder
from recorder.writer import SOFTWARE, TrialWriter
from sim.robot import SimRobot, TrialSetup

EPOCH_NS = 1_767_225_600 * 10**9  # 2026-01-01T00:00:00Z: batch files' host clock


@dataclass(frozen=True)
class TrialSpec:
    setup: TrialSetup
    trial_index: int
    path: Path
    epoch_ns: int
    latency_ms: float = 4.0
    jitter_ms: float = 3.0


@dataclass(frozen=True)
class TrialOutcome:
    path: Path
    status: str
    telemetry: int
    sim_seconds: float
    wall_seconds: float


def trial_seed(seed: int, *key: object) -> int:
    """A per-trial seed from the master seed and the trial's condition."""
    words = [seed & 0xFFFFFFFF] + [
        sum(ord(c) * 31**i for i, c in enumerate(str(k))) & 0xFFFFFFFF for k in key
    ]
    return int(np.random.SeedSequence(words).generate_state(1)[0])


def spec_trial_id(spec: TrialSpec) -> str:
    """The batch file's `trial_id`: a uuid5 of its spec, so the same spec gives the same file."""
    s = spec.setup
    name = (
        f"twip-sim:{s.scenario}:{s.payload_g:g}g:{s.payload_side}:{s.controller}"
        f":t{spec.trial_index}:seed{s.seed}"
    )
    return str(uuid.uuid5(uuid.NAMESPACE_URL, name))


def simulate_trial(spec: TrialSpec, extra_s: float = 1.0) -> TrialOutcome:
    """Run one trial to the end of its scenario (plus `extra_s`) and write its file."""
    wall0 = time.perf_counter()
    robot = SimRobot(spec.setup)
    rng = np.random.default_rng(spec.setup.seed ^ 0x5EED)
    writer = TrialWriter(spec.path)
    rec = TrialRecorder(writer, Decoder())
    s = spec.setup
    epoch = spec.epoch_ns
    meta = TrialMeta(
        scenario=s.scenario,
        payload_g=s.payload_g,
        payload_side=s.payload_side,
        controller=s.controller,
        trial_index=spec.trial_index,
        robot_id="twip-sim",
        source="sim",
        operator="twip-sim matrix",
        notes=robot.scenario.description,
        software=SOFTWARE,
        trial_id=spec_trial_id(spec),
    )
    writer.metadata(contract.META_TRIAL, meta.to_record())
    writer.metadata(contract.META_SIM, robot.metadata())
    rec.trial_event("start", f"simulated trial, seed {s.seed}", epoch)
    duration = robot.scenario.duration_s
    step = 0.05
    t = 0.0
    last_host = epoch
    while t < duration + extra_s - 1e-9:
        t = min(t + step, duration + extra_s)
        robot.advance_to(t)
        for tr in robot.pop_truth():
            ns = epoch + int(tr["t_s"] * 1e9)
            writer.write(contract.SIM_TRUTH.name, tr, ns, ns)
        for em in robot.pop_output(t):
            lat = spec.latency_ms + float(rng.exponential(spec.jitter_ms))
            host = max(last_host, epoch + int((em.t_s + lat / 1000) * 1e9))
            last_host = host
            rec.feed(em.data, host)
    # the recorder's exit: S to the robot, the ack, then the end event
    end_ns = epoch + int(t * 1e9)
    robot.command("S")
    rec.command("S", "script", "trial complete", end_ns)
    robot.advance_to(t + 0.1)
    for em in robot.pop_output(t + 0.1):
        host = max(last_host, epoch + int((em.t_s + spec.latency_ms / 1000) * 1e9))
        last_host = host
        rec.feed(em.data, host)
    status = "fell" if robot.tipped else "ok"
    rec.finish(max(last_host, end_ns) + 1, status, "scenario complete")
    return TrialOutcome(
        spec.path, status, robot.telemetry_sent, robot.t_s, time.perf_counter() - wall0
    )


MATRIX_SCENARIOS = ("speed_bump", "seesaw")
MATRIX_PAYLOADS = (10.0, 20.0, 35.0)
MATRIX_CONTROLLERS = ("lqr", "pid")


def matrix_specs(
    out: Path,
    trials: int,
    seed: int,
    scenarios: Iterable[str] = MATRIX_SCENARIOS,
    payloads: Iterable[float] = MATRIX_PAYLOADS,
    controllers: Iterable[str] = MATRIX_CONTROLLERS,
    baud: int = 9600,
) -> list[TrialSpec]:
    specs = []
    for n, (sc, pg, ctrl, i) in enumerate(
        itertools.product(scenarios, payloads, controllers, range(1, trials + 1))
    ):
        setup = TrialSetup(
            scenario=sc,
            controller=ctrl,
            payload_g=pg,
            seed=trial_seed(seed, sc, pg, ctrl, i),
            baud=baud,
        )
        epoch = EPOCH_NS + n * 60 * 10**9
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(epoch / 1e9))
        path = out / contract.trial_file_name(stamp, sc, pg, ctrl, i)
        specs.append(TrialSpec(setup, i, path, epoch))
    return specs


def _run(spec: TrialSpec) -> TrialOutcome:
    return simulate_trial(spec)


def run_specs(
    specs: list[TrialSpec],
    jobs: int | None = None,
    progress: Callable[[int, int, TrialOutcome], None] | None = None,
) -> list[TrialOutcome]:
    """Run trials across processes (all cores by default); existing files are replaced."""
    for s in specs:
        s.path.parent.mkdir(parents=True, exist_ok=True)
        if s.path.exists():
            s.path.unlink()
    jobs = jobs or os.cpu_count() or 1
    out: list[TrialOutcome] = []
    if jobs <= 1:
        for s in specs:
            o = _run(s)
            out.append(o)
            if progress:
                progress(len(out), len(specs), o)
        return out
    with ProcessPoolExecutor(max_workers=jobs) as ex:
        futs = [ex.submit(_run, s) for s in specs]
        for f in as_completed(futs):
            o = f.result()
            out.append(o)
            if progress:
                progress(len(out), len(specs), o)
    out.sort(key=lambda o: str(o.path))
    return out


def progress_bar(stream: object = sys.stderr) -> Callable[[int, int, TrialOutcome], None]:
    """A one-line progress bar on a TTY; nothing otherwise."""
    tty = getattr(stream, "isatty", lambda: False)()
    t0 = time.perf_counter()

    def show(done: int, total: int, o: TrialOutcome) -> None:
        if not tty:
            return
        width = 30
        fill = int(width * done / total)
        el = time.perf_counter() - t0
        bar = "#" * fill + "." * (width - fill)
        line = f"\r[{bar}] {done}/{total} trials  {el:5.1f} s  {o.path.name}"
        stream.write(line[:120].ljust(120))  # type: ignore[attr-defined]
        if done == total:
            stream.write("\n")  # type: ignore[attr-defined]
        stream.flush()  # type: ignore[attr-defined]

    return show
