"""`twip-record`: record one trial from a robot's serial link into an MCAP file."""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
from pathlib import Path
from typing import NoReturn

from recorder.errors import ConfigError, TrialAborted, TwipError, WriteError
from recorder.session import RecordOptions, record

EPILOG = """\
examples:
  twip-record --campaign plan.toml --port sim --out trials/bump   a campaign (docs/campaigns.md)
  twip-record --port sim --scenario speed_bump --payload-g 20     simulated robot, in process
  twip-record --port /dev/rfcomm0 --scenario seesaw --payload-g 35 --controller pid
  twip-record --port socket://127.0.0.1:7000 --duration 30
  twip-record --port /dev/ttyUSB0 --format csv --columns t_ms,pitch_deg,pwm_l,pwm_r

Ctrl-C (or SIGTERM) ends the trial: the robot is sent S, the file is finished.
The file is <out>/<YYYYmmdd-HHMMSS>_<scenario>_<payload>g_<controller>_t<NN>.mcap.
"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        """One line, naming the option (argparse's own text), exit 2."""
        self.exit(2, f"{self.prog}: {message} (see --help)\n")


# labels a campaign plan gives; on the command line with --campaign they are refused
PLAN_LABELS = (
    "scenario",
    "payload_g",
    "payload_side",
    "controller",
    "trial",
    "mission",
    "file",
    "seed",
)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = _Parser(
        prog="twip-record",
        description="Record a TWIP trial: serial telemetry (TWIP/1) and events into one MCAP file.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--recover",
        type=Path,
        metavar="FILE",
        help="rewrite an unfinished trial file (recorder killed) as a finished, "
        "indexed FILE.recovered.mcap, then exit",
    )
    ap.add_argument("--output", type=Path, help="with --recover: where to write")
    ap.add_argument(
        "--campaign",
        type=Path,
        metavar="PLAN.toml",
        help="run the campaign in this plan (docs/campaigns.md): every trial's labels "
        "from the plan, progress in OUT/campaign.json, the same command resumes",
    )
    ap.add_argument(
        "--port",
        help="serial device, pyserial URL (socket://, rfc2217://, loop://) or 'sim'",
    )
    ap.add_argument("--baud", type=int, default=9600, help="link speed in bit/s (9600)")
    ap.add_argument(
        "--format",
        dest="fmt",
        choices=("twip", "csv"),
        default="twip",
        help="TWIP/1 frames (default) or plain CSV lines",
    )
    ap.add_argument(
        "--columns",
        default="t_ms,pitch_deg,pwm_l,pwm_r",
        help="CSV mode: the column of each value (t_ms,pitch_deg,pwm_l,pwm_r"
        "[,pitch_rate_dps,enc_l,enc_r]; '_' skips one)",
    )
    ap.add_argument("--strict", action="store_true", help="reject frames without *CS")
    ap.add_argument("--out", type=Path, default=Path("trials"), help="output folder (trials/)")
    ap.add_argument("--file", type=Path, help="write to this file instead of the default name")
    ap.add_argument(
        "--scenario",
        help="flat (default), speed_bump, seesaw, payload_pickup, navigation or free text",
    )
    ap.add_argument("--payload-g", type=float, help="payload mass in grams (0)")
    ap.add_argument("--payload-side", choices=("left", "right"), help="(right)")
    ap.add_argument(
        "--controller",
        help="lqr (default), pid or free text (sim: also lqr_published, pid_published)",
    )
    ap.add_argument("--trial", type=int, help="trial number (default: next free in --out)")
    ap.add_argument("--note", default="", help="free-text note stored with the trial")
    ap.add_argument("--operator", default="", help="who ran the trial")
    ap.add_argument("--robot-id", default="", help="which robot")
    ap.add_argument(
        "--duration",
        type=float,
        help="seconds to record (default: until Ctrl-C; with --port sim, the scenario)",
    )
    ap.add_argument("--seed", type=int, help="--port sim: random seed of the simulated trial")
    ap.add_argument(
        "--firmware",
        type=Path,
        metavar="ELF",
        help="--port sim: run this sketch under simavr in the loop instead of the Python "
        "firmware model (make -C firmware sketch fil); its controller is yours: --controller "
        "labels it (lqr, the default, is the shipped sketch's)",
    )
    ap.add_argument(
        "--camera",
        default="none",
        help="overhead camera: none, sim (with --port sim), or what cv2.VideoCapture "
        "opens: a device index, a video file, a URL (http://127.0.0.1:P/stream.mjpg)",
    )
    ap.add_argument(
        "--camera-codec",
        choices=("jpeg", "h264"),
        default="h264",
        help="how camera frames are stored: h264 (default; /camera/video, "
        "foxglove.CompressedVideo, ~30x smaller) or jpeg (/camera/image, one JPEG per frame); "
        "the CCU tracks every raw frame either way",
    )
    ap.add_argument(
        "--mission",
        type=Path,
        help="mission file (TOML or JSON, docs/ccu.md): the CCU drives the robot "
        "through its waypoints",
    )
    ap.add_argument(
        "--arena-cm",
        type=float,
        nargs=2,
        default=(244.0, 244.0),
        metavar=("W", "H"),
        help="arena size between corner-marker centres",
    )
    ap.add_argument("--marker-size-cm", type=float, default=11.0, help="robot marker side (11)")
    ap.add_argument("--robot-marker-id", type=int, default=0)
    ap.add_argument(
        "--marker-height-cm",
        type=float,
        help="correct the pose for the marker's height above the floor and the "
        "logged pitch (straight-down camera; sim: on)",
    )
    ap.add_argument("--camera-height-cm", type=float, default=250.0)
    ap.add_argument(
        "--px-per-cm", type=float, help="image scale when the corner markers are not in view"
    )
    ap.add_argument(
        "--rerun",
        metavar="spawn|serve|PATH.rrd",
        help="live Rerun view: spawn a viewer, serve gRPC for one to connect, "
        "write an .rrd file, or a rerun+http:// URL (the view can drop updates, "
        "the trial file never does)",
    )
    ap.add_argument(
        "--foxglove",
        type=int,
        nargs="?",
        const=8765,
        metavar="PORT",
        help="serve the trial live to Foxglove or Lichtblick on ws://127.0.0.1:PORT (8765 "
        "when PORT is left out) over Foxglove's WebSocket protocol, foxglove.websocket.v1 "
        "under its new name foxglove.sdk.v1 (docs/viewers.md); same topics and schemas as "
        "the file; a slow client misses messages, the trial file never does",
    )
    ap.add_argument("--quiet", action="store_true", help="no live status line")
    return ap.parse_args(argv)


def _positive(opt: str, v: float | None, *, zero_ok: bool = False) -> None:
    if v is None:
        return
    if not math.isfinite(v) or (v < 0 if zero_ok else v <= 0):
        raise ConfigError(
            f"{opt} must be a finite number {'>= 0' if zero_ok else '> 0'}, not {v:g}"
        )


def _writable_dir(opt: str, d: Path) -> None:
    """`d` is a folder we can write, or one we can create."""
    p = d
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    if p.exists() and not p.is_dir():
        what = "is a file, not a folder" if p == d else f"cannot be created: {p} is a file"
        raise ConfigError(f"{opt} {d}: {what}")
    if not os.access(p, os.W_OK | os.X_OK):
        raise ConfigError(f"{opt} {d}: {p} is not writable")


def validate(a: argparse.Namespace) -> None:
    """Every option checked before anything is opened: a `ConfigError` naming the option."""
    if a.port is None:
        raise ConfigError("--port is required (or --recover FILE)")
    _positive("--payload-g", a.payload_g, zero_ok=True)
    if a.trial is not None and a.trial < 1:
        raise ConfigError(f"--trial must be >= 1, not {a.trial}")
    if a.baud <= 0:
        raise ConfigError(f"--baud must be > 0, not {a.baud}")
    _positive("--duration", a.duration)
    _positive("--marker-size-cm", a.marker_size_cm)
    _positive("--arena-cm", a.arena_cm[0])
    _positive("--arena-cm", a.arena_cm[1])
    _positive("--camera-height-cm", a.camera_height_cm)
    _positive("--px-per-cm", a.px_per_cm)
    _positive("--marker-height-cm", a.marker_height_cm, zero_ok=True)
    if not 0 <= a.robot_marker_id < 50:
        raise ConfigError(f"--robot-marker-id must be 0-49 (DICT_4X4_50), not {a.robot_marker_id}")
    if a.seed is not None and a.seed < 0:
        raise ConfigError(f"--seed must be >= 0, not {a.seed}")
    if a.foxglove is not None and not 1 <= a.foxglove <= 65535:
        raise ConfigError(f"--foxglove PORT must be 1-65535, not {a.foxglove}")
    if a.firmware is not None and a.port != "sim":
        raise ConfigError(
            "--firmware needs --port sim (for twip-sim serve --firmware, record its pty instead)"
        )
    if a.firmware is not None and not a.firmware.is_file():
        raise ConfigError(f"--firmware {a.firmware}: no such file")
    _writable_dir("--out", a.out)
    if a.file is not None:
        if a.file.is_dir():
            raise ConfigError(f"--file {a.file}: is a folder")
        if not a.file.parent.is_dir():
            raise ConfigError(f"--file {a.file}: the folder {a.file.parent} does not exist")
    if a.camera != "none" and a.camera_codec == "h264":
        from recorder.video import check_available

        check_available()  # a VideoError (a ConfigError) names --camera-codec
    if a.campaign is None and a.mission is not None:
        if a.camera == "none":
            raise ConfigError("--mission needs a camera (--camera SRC or sim)")
        from recorder.mission import Mission

        Mission.load(a.mission)  # a MissionError names the file
    from recorder.csv_mode import CsvDecoder

    if a.fmt == "csv":
        try:
            CsvDecoder(tuple(c.strip() for c in a.columns.split(",")))
        except ValueError as e:
            raise ConfigError(f"--columns: {e}") from e


def options(a: argparse.Namespace) -> RecordOptions:
    return RecordOptions(
        port=a.port,
        out=a.out,
        baud=a.baud,
        fmt=a.fmt,
        columns=tuple(c.strip() for c in a.columns.split(",")),
        strict=a.strict,
        scenario=a.scenario if a.scenario is not None else "flat",
        payload_g=a.payload_g if a.payload_g is not None else 0.0,
        payload_side=a.payload_side or "right",
        controller=a.controller if a.controller is not None else "lqr",
        trial=a.trial,
        note=a.note,
        operator=a.operator,
        robot_id=a.robot_id,
        duration=a.duration,
        seed=a.seed,
        firmware=a.firmware,
        file=a.file,
        status=False if a.quiet else None,
        camera=a.camera,
        camera_codec=a.camera_codec,
        mission=a.mission,
        arena_w_cm=a.arena_cm[0],
        arena_h_cm=a.arena_cm[1],
        marker_size_cm=a.marker_size_cm,
        robot_marker_id=a.robot_marker_id,
        camera_height_cm=a.camera_height_cm,
        marker_height_cm=a.marker_height_cm,
        rerun=a.rerun,
        foxglove=a.foxglove,
        px_per_cm=a.px_per_cm,
    )


def _recover(a: argparse.Namespace) -> int:
    from recorder.errors import RecoverError
    from recorder.recover import recover

    try:
        r = recover(a.recover, a.output)
    except RecoverError as e:
        print(f"twip-record: {e}", file=sys.stderr)
        return 1
    print(f"twip-record: {r.describe()}", file=sys.stderr)
    if r.output is not None:
        print(r.output)
    return 0


def _campaign(a: argparse.Namespace) -> int:
    from recorder.campaign import load_plan
    from recorder.campaign_run import CampaignRunner

    given = [k for k in PLAN_LABELS if getattr(a, k) is not None]
    if given:
        opt = "--" + given[0].replace("_", "-")
        raise ConfigError(
            f"{opt}: with --campaign the plan {a.campaign} gives it (every trial's labels "
            "and the seed come from the plan)"
        )
    plan = load_plan(a.campaign)
    runner = CampaignRunner(plan, options(a), a.out, unattended=a.port == "sim")
    return runner.run()


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    if a.recover is not None:
        return _recover(a)
    try:
        validate(a)
        if a.campaign is not None:
            return _campaign(a)
    except ConfigError as e:
        print(f"twip-record: {e}", file=sys.stderr)
        return 2
    except (WriteError, TrialAborted) as e:
        print(f"twip-record: {e}; the campaign stopped (the same command resumes)", file=sys.stderr)
        return 1
    except TwipError as e:
        print(f"twip-record: {e}", file=sys.stderr)
        return 2
    return _record(options(a))


def _record(opts: RecordOptions) -> int:
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        res = record(opts, stop)
    except WriteError as e:
        print(f"twip-record: WRITE FAILED: {e}", file=sys.stderr)
        return 1
    except TrialAborted as e:
        print(f"twip-record: {e}; the robot was stopped", file=sys.stderr)
        return 1
    except (TwipError, ValueError) as e:
        print(f"twip-record: {e}", file=sys.stderr)
        return 2
    except Exception as e:
        print(f"twip-record: recorder error, trial aborted and robot stopped: {e}", file=sys.stderr)
        return 1
    ln = res.link
    for line in res.summaries:
        print(line, file=sys.stderr)
    if res.telemetry == 0:
        from recorder.campaign_run import no_telemetry_hint

        print(f"{res.path}  [no telemetry] {no_telemetry_hint(opts)}", file=sys.stderr)
        print(res.path)
        return 1
    print(
        f"{res.path}  [{res.status}] {res.reason}; {res.telemetry} telemetry frames, "
        f"{ln['bad_checksum']} bad checksum, {ln['malformed']} malformed, "
        f"{ln['overlong']} overlong, {ln['lost_frames']} lost",
        file=sys.stderr,
    )
    print(res.path)
    return 0 if res.status in ("ok", "fell") else 1


if __name__ == "__main__":
    sys.exit(main())
