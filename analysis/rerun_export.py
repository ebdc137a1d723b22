"""Trial files to Rerun recordings (`twip-report FILES --rerun OUT`), with columnar bulk logging.

Rerun's own MCAP import leaves JSON telemetry undecoded; this converter makes
it plottable. The layout (shared with the recorder's live view, `analysis.live_view`):

| entity | archetype | from |
|---|---|---|
| `robot/pitch_deg` | Scalars | `/robot/telemetry` |
| `robot/pwm/left`, `robot/pwm/right` | Scalars | `/robot/telemetry` |
| `camera/image` | EncodedImage (JPEG) or VideoStream (H.264) | `/camera/image` or `/camera/video` |
| `camera/image/markers` | LineStrips2D (outlines, labelled with ids) | `/ccu/markers` |
| `camera/image/path` | LineStrips2D (the robot's path so far, px) | `/ccu/pose` |
| `camera/image/ideal` | LineStrips2D (the plan, static, px) | `plan` + `arena` metadata |
| `events` | TextLog | `/trial/event`, `/robot/event` |
| `commands` | TextLog | `/ccu/command` |

Timeline `robot_time`: seconds of robot time from the trial's first telemetry
sample (the analysis time base).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from analysis.loader import Trial, load_trial
from recorder import contract
from recorder.mcapscan import scan_file

TIMELINE = "robot_time"
APP_ID = "twip"


def _rr() -> Any:
    import rerun as rr

    return rr


def ideal_px(trial_meta: dict[str, dict[str, str]]) -> np.ndarray | None:
    """The planned path in image px (inverse of the arena homography), if known."""
    plan = trial_meta.get(contract.META_PLAN)
    arena = trial_meta.get(contract.META_ARENA)
    if not plan or not arena:
        return None
    try:
        wps = json.loads(plan.get("waypoints_cm", "[]"))
        start = json.loads(plan.get("start_cm", "null"))
        pts = np.array(([start] if start else []) + wps, dtype=float)
        if arena.get("homography"):
            h = np.linalg.inv(np.array(json.loads(arena["homography"]), dtype=float))
            q = np.c_[pts, np.ones(len(pts))] @ h.T
            return np.asarray(q[:, :2] / q[:, 2:3], dtype=float)
        if arena.get("px_per_cm"):
            return pts * float(arena["px_per_cm"])
    except (ValueError, np.linalg.LinAlgError):
        return None
    return None


def marker_strips(markers: list[dict[str, Any]]) -> tuple[list[np.ndarray], list[str]]:
    strips, labels = [], []
    for m in markers:
        c = np.asarray(m["corners_px"], dtype=float)
        strips.append(np.vstack([c, c[:1]]))
        labels.append(str(m["id"]))
    return strips, labels


def export_trial(path: str | Path, out: str | Path) -> dict[str, int]:
    """Write one trial file as a Rerun recording; returns counts of what was logged."""
    rr = _rr()
    trial = load_trial(path)
    tel = trial.telemetry
    rec = rr.RecordingStream(APP_ID, recording_id=Path(path).stem)
    rec.save(str(out))
    counts = {"telemetry": 0, "frames": 0, "events": 0, "commands": 0, "poses": 0}
    if not tel.empty:
        t = tel["t_s"].to_numpy(dtype=float)
        idx = [rr.TimeColumn(TIMELINE, duration=t)]
        for name, col in (
            ("robot/pitch_deg", "pitch_deg"),
            ("robot/pwm/left", "pwm_left"),
            ("robot/pwm/right", "pwm_right"),
        ):
            rec.send_columns(
                name,
                indexes=idx,
                columns=rr.Scalars.columns(scalars=tel[col].to_numpy(dtype=float)),
            )
        counts["telemetry"] = len(t)
    counts["frames"] = _export_frames(rr, rec, trial)
    counts["events"] = _export_text(rr, rec, trial)
    counts["commands"] = _export_commands(rr, rec, trial)
    counts["poses"] = _export_overlays(rr, rec, trial)
    rec.flush()
    rec.disconnect()
    return counts


def _robot_t(trial: Trial, pub: np.ndarray) -> np.ndarray:
    tel = trial.telemetry
    if tel.empty:
        return (pub - pub[0]) / 1e9 if len(pub) else pub
    tp = tel["publish_time_ns"].to_numpy(dtype=float)
    tt = tel["t_s"].to_numpy(dtype=float)
    if len(tp) > 1:
        return np.asarray(np.interp(pub.astype(float), tp, tt, left=np.nan, right=np.nan))
    return np.asarray(tt[0] + (pub - tp[0]) / 1e9, dtype=float)


def _export_frames(rr: Any, rec: Any, trial: Trial) -> int:
    """Camera frames on `camera/image`: JPEG as EncodedImage, H.264 as VideoStream."""
    if not trial.camera_frames:
        return 0
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo

    from recorder.mcapscan import Scan
    from recorder.video import is_keyframe

    scan = Scan()
    batches: dict[str, tuple[list[bytes], list[int]]] = {
        contract.CAMERA_IMAGE_TOPIC: ([], []),
        contract.CAMERA_VIDEO_TOPIC: ([], []),
    }
    video_started = [False]
    sent = [0]

    def sink(cid: int, _log: int, pub: int, data: memoryview) -> None:
        topic = scan.channels[cid].topic
        msg = CompressedVideo() if topic == contract.CAMERA_VIDEO_TOPIC else CompressedImage()
        msg.ParseFromString(bytes(data))
        blobs, pubs = batches[topic]
        blobs.append(bytes(msg.data))
        pubs.append(pub)
        if len(blobs) >= 300:  # bounded memory: send in batches
            flush(topic)

    def flush(topic: str) -> None:
        blobs, pubs = batches[topic]
        if not blobs:
            return
        t = _robot_t(trial, np.array(pubs, dtype=np.int64))
        t = np.where(np.isnan(t), _extrapolate(trial, np.array(pubs)), t)
        idx = [rr.TimeColumn(TIMELINE, duration=t)]
        if topic == contract.CAMERA_VIDEO_TOPIC:
            if not video_started[0]:  # the codec once, static (Rerun's advice)
                video_started[0] = True
                rec.log("camera/image", rr.VideoStream(codec=rr.VideoCodec.H264), static=True)
            cols = rr.VideoStream.columns(sample=blobs, is_keyframe=[is_keyframe(b) for b in blobs])
        else:
            cols = rr.EncodedImage.columns(blob=blobs, media_type=["image/jpeg"] * len(blobs))
        rec.send_columns("camera/image", indexes=idx, columns=cols)
        sent[0] += len(blobs)
        blobs.clear()
        pubs.clear()

    scan_file(str(trial.path), want=lambda tp: tp in batches, sink=sink, scan=scan)
    for topic in batches:
        flush(topic)
    return sent[0]


def _extrapolate(trial: Trial, pub: np.ndarray) -> np.ndarray:
    tel = trial.telemetry
    tp = tel["publish_time_ns"].to_numpy(dtype=float)
    tt = tel["t_s"].to_numpy(dtype=float)
    before = tt[0] + (pub - tp[0]) / 1e9
    after = tt[-1] + (pub - tp[-1]) / 1e9
    return np.asarray(np.where(pub < tp[0], before, after), dtype=float)


def _export_text(rr: Any, rec: Any, trial: Trial) -> int:
    rows: list[tuple[float, str]] = []
    for topic, key in ((contract.TRIAL_EVENT.name, "kind"), (contract.ROBOT_EVENT.name, "code")):
        df = trial.df(topic)
        for _, r in df.iterrows():
            text = f"{r.get(key)}: {r.get('text', '')}"
            if isinstance(r.get("status"), str):
                text += f" [{r['status']}]"
            rows.append((float(r["t_s"]), text))
    if not rows:
        return 0
    rows.sort()
    rec.send_columns(
        "events",
        indexes=[rr.TimeColumn(TIMELINE, duration=[r[0] for r in rows])],
        columns=rr.TextLog.columns(text=[r[1] for r in rows]),
    )
    return len(rows)


def _export_commands(rr: Any, rec: Any, trial: Trial) -> int:
    df = trial.df(contract.COMMAND.name)
    if df.empty:
        return 0
    text = [
        f"{c} ({s}): {r}" for c, s, r in zip(df["command"], df["source"], df["reason"], strict=True)
    ]
    rec.send_columns(
        "commands",
        indexes=[rr.TimeColumn(TIMELINE, duration=df["t_s"])],
        columns=rr.TextLog.columns(text=text),
    )
    return len(df)


def _export_overlays(rr: Any, rec: Any, trial: Trial) -> int:
    ideal = ideal_px(trial.metadata)
    if ideal is not None:
        rec.log("camera/image/ideal", rr.LineStrips2D([ideal], colors=[(80, 200, 80)]), static=True)
    mk = trial.df(contract.MARKERS.name)
    if not mk.empty:
        for t, ms in zip(mk["t_s"], mk["markers"], strict=True):
            strips, labels = marker_strips(ms)
            rec.set_time(TIMELINE, duration=float(t))
            rec.log(
                "camera/image/markers",
                rr.LineStrips2D(strips, labels=labels, colors=[(255, 60, 60)]),
            )
    pose = trial.df(contract.POSE.name)
    if pose.empty:
        return 0
    xy = pose[["x_px", "y_px"]].to_numpy(dtype=float)
    # the path so far at each pose: one growing strip, decimated to keep the file small
    step = max(1, len(xy) // 400)
    for i in range(step - 1, len(xy), step):
        rec.set_time(TIMELINE, duration=float(pose["t_s"].iloc[i]))
        rec.log("camera/image/path", rr.LineStrips2D([xy[: i + 1]], colors=[(60, 120, 255)]))
    return len(xy)


def export(files: list[Path], out: Path) -> list[tuple[Path, Path, dict[str, int]]]:
    """One file -> OUT.rrd (if OUT ends in .rrd); several -> OUT/<trial>.rrd each."""
    results = []
    if len(files) == 1 and out.suffix == ".rrd":
        out.parent.mkdir(parents=True, exist_ok=True)
        results.append((files[0], out, export_trial(files[0], out)))
        return results
    out.mkdir(parents=True, exist_ok=True)
    for f in files:
        dst = out / (f.stem + ".rrd")
        results.append((f, dst, export_trial(f, dst)))
    return results
