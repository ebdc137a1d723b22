"""Loading trial files: `load_trial(path)` -> a `Trial` of pandas DataFrames on robot time.

Reading is sequential and tolerant: a file the recorder never finished (killed,
power cut) is read up to its last complete chunk, with a warning; damaged,
refused and duplicated chunks are skipped by the scanner and its warnings kept.
Payloads are decoded per topic in one `json.loads` call over all of that topic's
messages; a message that does not decode or does not fit its schema (bad JSON,
`NaN`/`Infinity`, a number overflowing to infinity, not an object, a wrong type,
a telemetry sample without t_robot_ms, pitch_deg or pwm) is left out and counted
("N telemetry messages undecodable, skipped"), never turned into a NaN row. A
file whose telemetry is all damaged is a `TrialLoadError`.

Time base: seconds of robot time from the trial's first telemetry sample
(`t_s`). Robot `millis()` is unwrapped across the 32-bit wrap; records that
carry `t_robot_ms` are placed against the nearest telemetry sample, so a robot
reboot (millis restarting) does not tear the time axis; records without it
(trial events, CCU records) are placed by their `publish_time` through the
telemetry's own publish-to-robot-time relation.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from recorder import contract
from recorder.errors import ScanError, TrialLoadError, os_reason
from recorder.mcapscan import Scan, scan_file
from recorder.metadata import TrialMetadata
from recorder.robot_time import robot_seconds, signed_step_ms


@dataclass
class Trial:
    """One trial file, loaded: a DataFrame per topic on robot time, and its metadata.

    Every frame has `t_s` (robot seconds from the first telemetry sample),
    `log_time_ns` and `publish_time_ns` (host epoch ns), and the topic's
    payload fields (docs/file-format.md, "Topics"). A topic the file does not
    have is an empty DataFrame.
    """

    path: Path
    metadata: dict[str, dict[str, str]]  # the records as recorded, strings
    topics: dict[str, pd.DataFrame]
    warnings: list[str] = field(default_factory=list)
    finished: bool = True
    camera_frames: int = 0

    def df(self, topic: str) -> pd.DataFrame:
        """The topic's DataFrame; empty (no rows) when the file has none."""
        return self.topics.get(topic, pd.DataFrame())

    @functools.cached_property
    def meta(self) -> TrialMetadata:
        """The metadata records, typed (numbers as numbers)."""
        return TrialMetadata.parse(self.metadata)

    @property
    def trial_meta(self) -> dict[str, str]:
        """The `trial` record as recorded (strings)."""
        return self.metadata.get(contract.META_TRIAL, {})

    @property
    def telemetry(self) -> pd.DataFrame:
        """`/robot/telemetry`: pitch_deg, pwm_left, pwm_right, seq, t_robot_ms, ..."""
        return self.df(contract.TELEMETRY.name)

    @property
    def events(self) -> pd.DataFrame:
        """`/trial/event`: kind, text, status (start, end, disturbance, payload_lift, ...)."""
        return self.df(contract.TRIAL_EVENT.name)

    @property
    def robot_events(self) -> pd.DataFrame:
        """`/robot/event`: the robot's own events (code, text)."""
        return self.df(contract.ROBOT_EVENT.name)

    @property
    def pose(self) -> pd.DataFrame:
        """`/ccu/pose`: the robot's pose from the overhead camera (px, and cm when calibrated)."""
        return self.df(contract.POSE.name)

    @property
    def commands(self) -> pd.DataFrame:
        """`/ccu/command`: every command byte sent to the robot, with source and reason."""
        return self.df(contract.COMMAND.name)


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number")


_TYPES: dict[str, tuple[type, ...]] = {
    "integer": (int,),
    "number": (int, float),
    "string": (str,),
    "boolean": (bool,),
    "array": (list,),
    "object": (dict,),
}


# Keys a message must have to be a row. The other schema-required keys are type-checked
# when present but not demanded, so files written before a field was added still load.
_MUST = {
    contract.TELEMETRY.name: ("t_robot_ms", "pitch_deg", "pwm_left", "pwm_right"),
    contract.TRIAL_EVENT.name: ("kind",),
}


@functools.cache
def _fields(topic: str) -> tuple[tuple[str, ...], tuple[tuple[str, tuple[type, ...], bool], ...]]:
    """The keys a message must have, and (key, types, required) for every typed property."""
    t = contract.JSON_TOPICS.get(topic)
    if t is None:
        return (), ()
    req = tuple(t.schema.get("required", ()))
    props = t.schema.get("properties", {})
    typed = tuple(
        (k, _TYPES[v["type"]], k in req) for k, v in props.items() if v.get("type") in _TYPES
    )
    return _MUST.get(topic, ()), typed


def _valid(topic: str, m: Any) -> bool:
    """A decoded message fits its schema: an object with the keys it must have (or, for
    other topics, at least one known key), every typed field present of its type (an
    integer is not a bool or a float; null only where optional), every number finite."""
    if not isinstance(m, dict):
        return False
    must, typed = _fields(topic)
    if any(k not in m for k in must) or (typed and not any(k in m for k, _t, _r in typed)):
        return False
    for k, types, required in typed:
        if k not in m:
            continue
        v = m[k]
        if v is None and not required:
            continue
        if isinstance(v, bool) and bool not in types:
            return False
        if not isinstance(v, types):
            return False
        if isinstance(v, float) and not math.isfinite(v):
            return False
    return True


def _decode_json(topic: str, datas: list[bytes]) -> tuple[list[dict[str, Any]], list[int]]:
    """The messages that decode and fit the schema, and the indexes of those kept.

    Bad JSON, `NaN`/`Infinity` (not JSON), numbers that overflow to infinity,
    non-objects and wrong types are left out, never turned into empty or NaN rows."""
    try:
        msgs = json.loads(b"[" + b",".join(datas) + b"]", parse_constant=_no_constant)
    except ValueError:
        msgs = []
        for d in datas:
            try:
                msgs.append(json.loads(d, parse_constant=_no_constant))
            except ValueError:
                msgs.append(None)
    keep = [i for i, m in enumerate(msgs) if _valid(topic, m)]
    return [msgs[i] for i in keep], keep


def _frame(scan: Scan, cid: int, warnings: list[str]) -> pd.DataFrame | None:
    topic = scan.channels[cid].topic
    datas = scan.data[cid]
    msgs, keep = _decode_json(topic, datas)
    if len(keep) < len(datas):
        name = "telemetry" if topic == contract.TELEMETRY.name else topic
        warnings.append(f"{len(datas) - len(keep)} {name} messages undecodable, skipped")
    if not keep:
        return None
    df = pd.DataFrame.from_records(msgs)
    idx = np.asarray(keep, dtype=np.int64)
    df["log_time_ns"] = np.asarray(scan.log[cid], dtype=np.int64)[idx]
    df["publish_time_ns"] = np.asarray(scan.pub[cid], dtype=np.int64)[idx]
    return df


def _anchor_robot_ms(
    ev_ms: np.ndarray,
    ev_pub: np.ndarray,
    tel_pub: np.ndarray,
    tel_ms: np.ndarray,
    tel_t: np.ndarray,
) -> np.ndarray:
    """Robot seconds of records with t_robot_ms, from the nearest telemetry sample."""
    i = np.clip(np.searchsorted(tel_pub, ev_pub), 0, len(tel_pub) - 1)
    j = np.clip(i - 1, 0, len(tel_pub) - 1)
    near = np.where(np.abs(tel_pub[j] - ev_pub) < np.abs(tel_pub[i] - ev_pub), j, i)
    return tel_t[near] + signed_step_ms(tel_ms[near], ev_ms) / 1000.0


def _by_publish(pub: np.ndarray, tel_pub: np.ndarray, tel_t: np.ndarray) -> np.ndarray:
    """Robot seconds of host-timed records, by the telemetry's publish-to-robot relation."""
    if len(tel_pub) == 1:
        return np.asarray(tel_t[0] + (pub - tel_pub[0]) / 1e9, dtype=float)
    t = np.interp(pub, tel_pub, tel_t)
    lo = pub < tel_pub[0]
    hi = pub > tel_pub[-1]
    t[lo] = tel_t[0] + (pub[lo] - tel_pub[0]) / 1e9
    t[hi] = tel_t[-1] + (pub[hi] - tel_pub[-1]) / 1e9
    return np.asarray(t, dtype=float)


def load_trial(path: str | Path, topics: set[str] | None = None) -> Trial:
    """Read a trial file. Raises `TrialLoadError` when it is not a readable MCAP file.

    `topics` limits which JSON topics are decoded (all by default).
    """
    path = Path(path)

    def want(topic: str) -> bool:
        return topic not in contract.CAMERA_TOPICS and (topics is None or topic in topics)

    try:
        scan = scan_file(str(path), want)
    except OSError as e:
        raise TrialLoadError(f"cannot open: {os_reason(e)}", path) from e
    except ScanError as e:
        raise TrialLoadError(getattr(e, "reason", str(e)), path) from e
    warnings: list[str] = list(scan.warnings)  # damaged, refused, duplicated chunks
    n_msgs = sum(scan.counts.values())
    if not scan.finished:
        if n_msgs == 0:
            why = "".join(f"; {w}" for w in scan.warnings)
            torn = f" ({scan.torn})" if scan.torn else ""
            raise TrialLoadError(f"truncated before any data{torn}{why}", path)
        salv = (
            f", {scan.salvaged_from_torn_chunk} of them from the torn last chunk"
            if scan.salvaged_from_torn_chunk
            else ""
        )
        warnings.append(
            f"unfinished file (the recorder did not close it): recovered {n_msgs} messages{salv}"
        )
    frames: dict[str, pd.DataFrame] = {}
    camera = 0
    for cid, ch in scan.channels.items():
        if ch.topic in contract.CAMERA_TOPICS:  # JPEG images or H.264 video: frames
            camera += scan.counts.get(cid, 0)
            continue
        if ch.message_encoding != contract.JSON_ENCODING or not scan.data.get(cid):
            continue
        df = _frame(scan, cid, warnings)
        if df is not None:
            frames[ch.topic] = df
    tel_wanted = topics is None or contract.TELEMETRY.name in topics
    if tel_wanted and contract.TELEMETRY.name not in frames and (scan.warnings or warnings):
        raise TrialLoadError("no usable telemetry: " + "; ".join(warnings), path)
    _place_in_robot_time(frames)
    return Trial(path, scan.metadata, frames, warnings, scan.finished, camera)


def _place_in_robot_time(frames: dict[str, pd.DataFrame]) -> None:
    tel = frames.get(contract.TELEMETRY.name)
    if tel is None or tel.empty:
        return
    tel = tel.sort_values("publish_time_ns", kind="stable").reset_index(drop=True)
    frames[contract.TELEMETRY.name] = tel
    tel_pub = tel["publish_time_ns"].to_numpy()
    tel_ms = tel["t_robot_ms"].to_numpy(dtype=np.int64)
    tel_t = robot_seconds(tel_ms, tel_pub)
    tel["t_s"] = tel_t
    for topic, df in frames.items():
        if topic == contract.TELEMETRY.name or df.empty:
            continue
        pub = df["publish_time_ns"].to_numpy()
        t = _by_publish(pub.astype(np.float64), tel_pub.astype(np.float64), tel_t)
        if "t_robot_ms" in df.columns:
            has = df["t_robot_ms"].notna().to_numpy()
            if has.any():
                ms = df["t_robot_ms"].to_numpy()[has].astype(np.int64)
                t[has] = _anchor_robot_ms(ms, pub[has], tel_pub, tel_ms, tel_t)
        df["t_s"] = t


def clock_drift_ppm(trial: Trial) -> float | None:
    cs = trial.df(contract.CLOCK_SYNC.name)
    if cs.empty or "drift_ppm" not in cs.columns:
        return None
    v = float(cs["drift_ppm"].iloc[-1])
    return v if math.isfinite(v) else None
