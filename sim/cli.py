"""`twip-sim`: the simulated robot, live on a pseudo-terminal or in batch."""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from recorder.errors import ConfigError, LinkError, os_reason
from sim.params import CONTROLLERS
from sim.scenarios import SCENARIOS

if TYPE_CHECKING:
    from sim.robot import SimRobot, TrialSetup

EPILOG = """\
examples:
  twip-sim serve --scenario speed_bump --payload-g 20     prints the pty path to record
  twip-sim serve --tcp 7000                               record with --port socket://127.0.0.1:7000
  twip-sim serve --firmware firmware/build/twip_robot.elf --scenario speed_bump --payload-g 20
                                                          the real sketch under simavr, in the loop
  twip-record --port /dev/pts/5 --scenario speed_bump --payload-g 20
  twip-sim matrix --out trials/ --trials 5 --seed 1
"""


def _trial_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--scenario", default="flat", choices=sorted(SCENARIOS))
    ap.add_argument(
        "--controller",
        default="lqr",
        choices=CONTROLLERS,
        help="(lqr) the model's controller; with --firmware, the label of the sketch's own "
        "(USER CODE; the shipped sketch's is lqr)",
    )
    ap.add_argument("--payload-g", type=float, default=0.0)
    ap.add_argument("--payload-side", choices=("left", "right"), default="right")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--baud", type=int, default=9600, help="link speed to pace output at")
    ap.add_argument("--telemetry-hz", type=float, default=25.0)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        prog="twip-sim",
        description="Simulated TWIP robot: the paper's physics and firmware, speaking TWIP/1.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser(
        "serve",
        help="run the robot in real time on a pseudo-terminal; its scenario starts "
        "for each recorder that opens the link",
    )
    _trial_args(s)
    s.add_argument(
        "--firmware",
        type=Path,
        metavar="ELF",
        help="run this sketch (make -C firmware sketch fil) on a simulated ATmega328P in "
        "lockstep with the physics, in place of the Python firmware model: its UART is the "
        "link, its baud and telemetry rate are its own",
    )
    s.add_argument("--link", type=Path, help="also make this symlink to the pty (stable path)")
    s.add_argument(
        "--tcp",
        type=int,
        metavar="PORT",
        help="serve the link on 127.0.0.1:PORT instead of a pty (0: any free port)",
    )
    s.add_argument(
        "--duration", type=float, help="seconds to run, idle time included (default: until stopped)"
    )
    s.add_argument(
        "--camera-port",
        type=int,
        metavar="P",
        help="serve the overhead camera as MJPEG on http://127.0.0.1:P/stream.mjpg "
        "(0: any free port)",
    )
    s.add_argument(
        "--no-script",
        action="store_true",
        help="do not drive the scenario's operator script (leave it to the CCU)",
    )
    s.add_argument("--t0-ms", type=int, default=0, help="robot millis() at boot (test wraps)")
    s.add_argument("--clock-drift-ppm", type=float, default=0.0, help="robot crystal error")
    s.add_argument(
        "--corrupt",
        type=float,
        default=0.0,
        help="fraction of frames sent with a corrupted byte (tests)",
    )
    s.add_argument(
        "--noise",
        type=float,
        default=0.0,
        help="fraction of frames preceded by a garbage line (tests)",
    )
    s.add_argument("--sent-log", type=Path, help="write every frame sent as JSON lines (tests)")
    m = sub.add_parser("matrix", help="the paper's experiment matrix, in batch")
    m.add_argument("--out", type=Path, default=Path("trials"))
    m.add_argument("--trials", type=int, default=5, help="trials per condition (5)")
    m.add_argument("--seed", type=int, default=1)
    m.add_argument("--jobs", type=int, help="processes (default: all cores)")
    m.add_argument("--scenarios", default="speed_bump,seesaw")
    m.add_argument("--payloads", default="10,20,35", help="grams, comma-separated")
    m.add_argument("--controllers", default="lqr,pid")
    return ap.parse_args(argv)


def _number(opt: str, v: float | None, lo: float = 0.0, zero_ok: bool = False) -> None:
    """`v` finite and > lo (>= lo with zero_ok), or a `ConfigError` naming `opt`."""
    if v is None:
        return
    if not math.isfinite(v) or v < lo or (v == lo and not zero_ok):
        rel = ">=" if zero_ok else ">"
        raise ConfigError(f"{opt} must be a finite number {rel} {lo:g}, not {v!r}")


def _port(opt: str, v: int | None) -> None:
    if v is not None and not 0 <= v <= 65535:
        raise ConfigError(f"{opt} must be a TCP port 0-65535 (0: any free port), not {v}")


def validate(a: argparse.Namespace) -> None:
    """Every option checked before anything starts: a `ConfigError` naming the option."""
    if a.cmd == "serve":
        _number("--payload-g", a.payload_g, zero_ok=True)
        _number("--baud", a.baud)
        _number("--telemetry-hz", a.telemetry_hz)
        _number("--duration", a.duration)
        for opt, v in (("--corrupt", a.corrupt), ("--noise", a.noise)):
            _number(opt, v, zero_ok=True)
            if v > 1:
                raise ConfigError(f"{opt} is a fraction of frames, 0-1, not {v!r}")
        if not math.isfinite(a.clock_drift_ppm):
            raise ConfigError(f"--clock-drift-ppm must be finite, not {a.clock_drift_ppm!r}")
        if a.t0_ms < 0:
            raise ConfigError(f"--t0-ms must be >= 0, not {a.t0_ms}")
        _port("--tcp", a.tcp)
        _port("--camera-port", a.camera_port)
        if a.firmware is not None:
            firmware_conflicts(a.baud, a.telemetry_hz, a.t0_ms, a.clock_drift_ppm)
            from sim.fil import check_firmware

            check_firmware(a.firmware)
        for opt, path in (("--link", a.link), ("--sent-log", a.sent_log)):
            if path is not None and not path.parent.is_dir():
                raise ConfigError(f"{opt} {path}: the folder {path.parent} does not exist")
    else:
        if a.trials < 1:
            raise ConfigError(f"--trials must be >= 1, not {a.trials}")
        if a.jobs is not None and a.jobs < 1:
            raise ConfigError(f"--jobs must be >= 1, not {a.jobs}")
        try:
            payloads = [float(p) for p in a.payloads.split(",")]
        except ValueError:
            raise ConfigError(
                f"--payloads must be grams, comma-separated: {a.payloads!r}"
            ) from None
        for g in payloads:
            _number("--payloads", g, zero_ok=True)
        for opt, given, known in (
            ("--scenarios", a.scenarios, SCENARIOS),
            ("--controllers", a.controllers, CONTROLLERS),
        ):
            names = [n for n in given.split(",") if n]
            bad = [n for n in names if n not in known]
            if bad or not names:
                raise ConfigError(f"{opt}: unknown {bad or given!r} (known: {', '.join(known)})")


def firmware_conflicts(
    baud: int, telemetry_hz: float, t0_ms: int = 0, drift_ppm: float = 0.0
) -> None:
    """With --firmware the sketch sets its baud, telemetry rate and clock: refuse those.

    --controller stays: it is the label of the sketch's own controller (USER CODE).
    """
    for opt, given, default in (
        ("--baud", baud, 9600),
        ("--telemetry-hz", telemetry_hz, 25.0),
        ("--t0-ms", t0_ms, 0),
        ("--clock-drift-ppm", drift_ppm, 0.0),
    ):
        if given != default:
            raise ConfigError(
                f"{opt} does not apply with --firmware: the sketch sets its own "
                "(baud, telemetry rate, clock)"
            )


def serve(a: argparse.Namespace) -> int:
    from sim.live import LiveSim, PtyEndpoint, TcpEndpoint, warm_up_kernel
    from sim.robot import SimRobot, TrialSetup

    # compiled (or loaded from numba's cache) before the port is announced, so no
    # recorder that attaches waits through a compile stall
    compile_s = warm_up_kernel()

    setup = TrialSetup(
        scenario=a.scenario,
        controller=a.controller,
        payload_g=a.payload_g,
        payload_side=a.payload_side,
        seed=a.seed,
        baud=a.baud,
        telemetry_hz=a.telemetry_hz,
        t0_ms=a.t0_ms,
        clock_drift_ppm=a.clock_drift_ppm,
        script=not a.no_script,
    )
    make_robot: Callable[[TrialSetup], SimRobot] = SimRobot
    baud: int | None = a.baud
    if a.firmware is not None:
        from sim.fil import check_firmware
        from sim.fil_kernel import warm_up
        from sim.fil_robot import make_robot as fil_factory

        warm_up()
        factory = fil_factory(check_firmware(a.firmware))
        make_robot, baud = factory, factory.baud
    robot = make_robot(setup)
    try:
        endpoint: PtyEndpoint | TcpEndpoint = (
            TcpEndpoint(a.tcp) if a.tcp is not None else PtyEndpoint(a.link, hold_slave=False)
        )
    except OSError as e:
        what = f"--tcp {a.tcp}: cannot listen on 127.0.0.1" if a.tcp is not None else "the pty"
        if a.tcp is None and a.link is not None:
            what = f"--link {a.link}: cannot make the pty or its symlink"
        raise LinkError(f"{what}: {os_reason(e)}") from e
    log = open(a.sent_log, "w") if a.sent_log else None
    sim = LiveSim(
        robot,
        endpoint,
        sent_log=log,
        corrupt_fraction=a.corrupt,
        noise_fraction=a.noise,
        fault_seed=a.seed,
        arm_on_attach=True,
        announce=lambda line: print(f"twip-sim: {line}", file=sys.stderr, flush=True),
        make_robot=make_robot,
    )
    stop = threading.Event()

    def on_signal(signum: int, _f: object) -> None:
        sim.stop_event.set()
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGUSR1, lambda _s, _f: sim.reboot())  # a robot reboot, for tests
    mjpeg = None
    if a.camera_port is not None:
        from recorder.mission import NAVIGATION
        from sim.camera import OverheadCamera, Placement, robot_renderer
        from sim.mjpeg import MjpegServer

        pl = Placement()
        if a.scenario == "navigation" and NAVIGATION.start_cm:
            pl = Placement(*NAVIGATION.start_cm, NAVIGATION.start_heading_deg or 0.0)
        mjpeg = MjpegServer(
            robot_renderer(lambda: sim.robot, OverheadCamera(seed=a.seed), pl), a.camera_port
        )
    print(f"twip-sim: robot on {endpoint.port}", flush=True)
    if mjpeg is not None:
        print(f"twip-sim: camera on {mjpeg.url}", flush=True)
    who = f"firmware {a.firmware.name} under simavr" if a.firmware else a.controller
    speed = f"{baud} bit/s" if baud is not None else "baud not known (UART0 not enabled)"
    print(
        f"twip-sim: {a.scenario}, {who}, {a.payload_g:g} g, seed {a.seed}, "
        f"{speed} (kernel ready in {compile_s:.1f} s); balancing idle until a "
        "recorder opens the link; Ctrl-C to stop",
        file=sys.stderr,
        flush=True,
    )
    print(
        f"twip-sim: record it with: {record_command(a, endpoint.port, baud)}",
        file=sys.stderr,
        flush=True,
    )
    begin = time.monotonic()
    try:
        sim.run(a.duration)
    finally:
        sim.close_robots()
        endpoint.close()
        if mjpeg is not None:
            mjpeg.close()
        if log:
            log.close()
    last_s = sim.robot.t_s if sim.armed else sim.last_recording_s
    last = f" (the last {last_s:.1f} s of robot time)" if last_s is not None else ""
    print(
        f"twip-sim: stopped after {sim.reboots} reboots, {sim.recordings} recordings{last}, "
        f"{time.monotonic() - begin:.1f} s served; "
        f"commands received: {''.join(sim.commands) or '-'}",
        file=sys.stderr,
    )
    return 0


def record_command(a: argparse.Namespace, port: str, baud: int | None) -> str:
    """The twip-record command line whose labels match this robot's scenario and payload."""
    argv = ["twip-record", "--port", port, "--scenario", a.scenario, "--payload-g"]
    argv.append(f"{a.payload_g:g}")
    if a.payload_side != "right":
        argv += ["--payload-side", a.payload_side]
    if a.controller != "lqr":
        argv += ["--controller", a.controller]
    if baud is not None and baud != 9600:
        argv += ["--baud", str(baud)]
    return " ".join(argv)


def matrix(a: argparse.Namespace) -> int:
    from sim.batch import matrix_specs, progress_bar, run_specs

    payloads = [float(p) for p in a.payloads.split(",")]
    scen = [s for s in a.scenarios.split(",") if s]
    ctrls = [c for c in a.controllers.split(",") if c]
    specs = matrix_specs(a.out, a.trials, a.seed, scen, payloads, ctrls)
    t0 = time.perf_counter()
    outs = run_specs(specs, a.jobs, progress_bar(sys.stderr))
    wall = time.perf_counter() - t0
    sim_s = sum(o.sim_seconds for o in outs)
    fell = sum(o.status == "fell" for o in outs)
    print(
        f"twip-sim: {len(outs)} trials ({fell} fell) in {wall:.1f} s wall, "
        f"{sim_s / wall:.0f}x real time, written to {a.out}/",
        file=sys.stderr,
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    try:
        validate(a)
    except ConfigError as e:
        print(f"twip-sim {a.cmd}: {e}", file=sys.stderr)
        return 2
    try:
        if a.cmd == "serve":
            return serve(a)
        return matrix(a)
    except LinkError as e:
        print(f"twip-sim {a.cmd}: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
