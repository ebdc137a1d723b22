"""`twip-record`: record one trial from a robot's serial link into an MCAP file."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from recorder.errors import TrialAborted, TwipError, WriteError
from recorder.session import RecordOptions, record

EPILOG = """\
examples:
  twip-record --port sim --scenario speed_bump --payload-g 20     simulated robot, in process
  twip-record --port /dev/rfcomm0 --scenario seesaw --payload-g 35 --controller pid
  twip-record --port socket://127.0.0.1:7000 --duration 30
  twip-record --port /dev/ttyUSB0 --format csv --columns t_ms,pitch_deg,pwm_l,pwm_r

Ctrl-C (or SIGTERM) ends the trial: the robot is sent S, the file is finished.
The file is <out>/<YYYYmmdd-HHMMSS>_<scenario>_<payload>g_<controller>_t<NN>.mcap.
"""


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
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
        default="flat",
        help="flat, speed_bump, seesaw, payload_pickup, navigation or free text",
    )
    ap.add_argument("--payload-g", type=float, default=0.0, help="payload mass in grams")
    ap.add_argument("--payload-side", choices=("left", "right"), default="right")
    ap.add_argument(
        "--controller",
        default="lqr",
        help="lqr, pid or free text (sim: also lqr_published, pid_published)",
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
        "--camera",
        default="none",
        help="overhead camera: none, sim (with --port sim), or what cv2.VideoCapture "
        "opens: a device index, a video file, a URL (http://127.0.0.1:P/stream.mjpg)",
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
    ap.add_argument("--quiet", action="store_true", help="no live status line")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    if a.recover is not None:
        from recorder.errors import RecoverError
        from recorder.recover import recover

        try:
            r = recover(a.recover, a.output)
        except RecoverError as e:
            print(f"twip-record: {e}", file=sys.stderr)
            return 1
        state = "was already finished" if r.was_finished else "was unfinished"
        print(
            f"twip-record: {r.source} {state}; {r.messages} messages written to {r.output}"
            f" ({r.salvaged_from_torn_chunk} salvaged from its torn last chunk)",
            file=sys.stderr,
        )
        print(r.output)
        return 0
    if a.port is None:
        print("twip-record: --port is required (or --recover FILE)", file=sys.stderr)
        return 2
    if a.mission is not None and a.camera == "none":
        print("twip-record: --mission needs a camera (--camera SRC or sim)", file=sys.stderr)
        return 2
    if a.duration is not None and a.duration <= 0:
        print("twip-record: --duration must be positive", file=sys.stderr)
        return 2
    try:
        from recorder.csv_mode import CsvDecoder

        columns = tuple(c.strip() for c in a.columns.split(","))
        if a.fmt == "csv":
            CsvDecoder(columns)
    except ValueError as e:
        print(f"twip-record: {e}", file=sys.stderr)
        return 2
    except Exception as e:
        print(f"twip-record: recorder error, trial aborted and robot stopped: {e}", file=sys.stderr)
        return 1
    opts = RecordOptions(
        port=a.port,
        out=a.out,
        baud=a.baud,
        fmt=a.fmt,
        columns=columns,
        strict=a.strict,
        scenario=a.scenario,
        payload_g=a.payload_g,
        payload_side=a.payload_side,
        controller=a.controller,
        trial=a.trial,
        note=a.note,
        operator=a.operator,
        robot_id=a.robot_id,
        duration=a.duration,
        seed=a.seed,
        file=a.file,
        status=False if a.quiet else None,
        camera=a.camera,
        mission=a.mission,
        arena_w_cm=a.arena_cm[0],
        arena_h_cm=a.arena_cm[1],
        marker_size_cm=a.marker_size_cm,
        robot_marker_id=a.robot_marker_id,
        camera_height_cm=a.camera_height_cm,
        marker_height_cm=a.marker_height_cm,
        rerun=a.rerun,
        px_per_cm=a.px_per_cm,
    )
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
