"""Loading trial files: `load_trial(path)` -> a `Trial` of pandas DataFrames on robot time.

Reading is sequential and tolerant: a file the recorder never finished (killed,
power cut) is read up to its last complete chunk, with a warning. Payloads are
decoded per topic in one `json.loads` call over all of that topic's messages.

Time base: seconds of robot time from the trial's first telemetry sample
(`t_s`). Robot `millis()` is unwrapped across the 32-bit wrap; records that
carry `t_robot_ms` are placed against the nearest telemetry sample, so a robot
reboot (millis restarting) does not tear the time axis; records without it
(trial events, CCU records) are placed by their `publish_time` through the
telemetry's own publish-to-robot-time relation.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from recorder import contract

WRAP_MS = 1 << 32
_MAGIC = b"\x89MCAP0\r\n"


class TrialLoadError(Exception):
    """A file that cannot be read as a trial at all."""


@dataclass
class Trial:
    path: Path
    metadata: dict[str, dict[str, str]]
    topics: dict[str, pd.DataFrame]
    warnings: list[str] = field(default_factory=list)
    finished: bool = True
    camera_frames: int = 0

    def df(self, topic: str) -> pd.DataFrame:
        """The topic's DataFrame; empty (no rows) when the file has none."""
        return self.topics.get(topic, pd.DataFrame())

    @property
    def trial_meta(self) -> dict[str, str]:
        return self.metadata.get(contract.META_TRIAL, {})

    @property
    def telemetry(self) -> pd.DataFrame:
        return self.df(contract.TELEMETRY.name)


@dataclass
class _Raw:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    msgs: dict[int, list[Message]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    finished: bool = False
    error: str | None = None


def _read_raw(path: Path) -> _Raw:
    raw = _Raw()
    try:
        f = open(path, "rb")
    except OSError as e:
        raise TrialLoadError(f"cannot open: {e.strerror or e}") from e
    with f:
        head = f.read(len(_MAGIC))
        if len(head) == 0:
            raise TrialLoadError("empty file")
        if head != _MAGIC:
            raise TrialLoadError("not an MCAP file (bad magic)")
        f.seek(0)
        try:
            for rec in StreamReader(f, record_size_limit=256 * 2**20).records:
                if isinstance(rec, Message):
                    raw.msgs.setdefault(rec.channel_id, []).append(rec)
                elif isinstance(rec, Channel):
                    raw.channels[rec.id] = rec
                elif isinstance(rec, Schema):
                    raw.schemas[rec.id] = rec
                elif isinstance(rec, Metadata):
                    raw.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Footer):
                    raw.finished = True
        except Exception as e:
            raw.error = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
    return raw


def _decode_json(msgs: list[Message]) -> list[dict[str, Any]]:
    if not msgs:
        return []
    blob = b"[" + b",".join(m.data for m in msgs) + b"]"
    try:
        out: list[dict[str, Any]] = json.loads(blob)
        return out
    except ValueError:
        good = []
        for m in msgs:
            try:
                good.append(json.loads(m.data))
            except ValueError:
                good.append({})
        return good


def _frame(msgs: list[Message]) -> pd.DataFrame:
    df = pd.DataFrame.from_records(_decode_json(msgs))
    df["log_time_ns"] = np.fromiter((m.log_time for m in msgs), dtype=np.int64, count=len(msgs))
    df["publish_time_ns"] = np.fromiter(
        (m.publish_time for m in msgs), dtype=np.int64, count=len(msgs)
    )
    return df


def robot_seconds(t_ms: np.ndarray, publish_ns: np.ndarray) -> np.ndarray:
    """Unwrapped robot time in seconds from the first sample.

    Steps of t_ms are taken modulo 2^32 (the wrap); a step that is not a
    plausible forward advance (a reboot: millis restarted) is replaced by the
    host-time step between the two samples.
    """
    t_ms = np.asarray(t_ms, dtype=np.int64)
    if len(t_ms) == 0:
        return np.zeros(0)
    d = np.diff(t_ms) % WRAP_MS
    host = np.diff(np.asarray(publish_ns, dtype=np.int64)) / 1e6
    reboot = np.abs(d - host) > 60_000
    step = np.where(reboot, np.maximum(host, 0.0), d)
    return np.concatenate([[0.0], np.cumsum(step)]) / 1000.0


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
    d = (np.asarray(ev_ms, dtype=np.int64) - tel_ms[near]) % WRAP_MS
    d = np.where(d >= WRAP_MS // 2, d - WRAP_MS, d)
    return tel_t[near] + d / 1000.0


def _by_publish(pub: np.ndarray, tel_pub: np.ndarray, tel_t: np.ndarray) -> np.ndarray:
    """Robot seconds of host-timed records, by the telemetry's publish-to-robot relation."""
    if len(tel_pub) == 1:
        return tel_t[0] + (pub - tel_pub[0]) / 1e9
    t = np.interp(pub, tel_pub, tel_t)
    lo = pub < tel_pub[0]
    hi = pub > tel_pub[-1]
    t[lo] = tel_t[0] + (pub[lo] - tel_pub[0]) / 1e9
    t[hi] = tel_t[-1] + (pub[hi] - tel_pub[-1]) / 1e9
    return t


def load_trial(path: str | Path, topics: set[str] | None = None) -> Trial:
    """Read a trial file. Raises `TrialLoadError` when it is not a readable MCAP file."""
    path = Path(path)
    raw = _read_raw(path)
    warnings: list[str] = []
    n_msgs = sum(len(v) for v in raw.msgs.values())
    if not raw.finished:
        if n_msgs == 0 and not raw.channels:
            raise TrialLoadError(
                "truncated before any data" + (f" ({raw.error})" if raw.error else "")
            )
        warnings.append(
            f"unfinished file (no summary{'; ' + raw.error if raw.error else ''}): "
            f"recovered {n_msgs} messages up to the last complete chunk"
        )
    frames: dict[str, pd.DataFrame] = {}
    camera = 0
    for cid, ch in raw.channels.items():
        msgs = raw.msgs.get(cid, [])
        if ch.topic == contract.CAMERA_IMAGE_TOPIC:
            camera = len(msgs)
            continue
        if ch.message_encoding != contract.JSON_ENCODING or not msgs:
            continue
        if topics is not None and ch.topic not in topics:
            continue
        frames[ch.topic] = _frame(msgs)
    _place_in_robot_time(frames)
    trial = Trial(path, raw.metadata, frames, warnings, raw.finished, camera)
    return trial


def _place_in_robot_time(frames: dict[str, pd.DataFrame]) -> None:
    tel = frames.get(contract.TELEMETRY.name)
    if tel is None or tel.empty:
        return
    tel.sort_values("publish_time_ns", inplace=True, kind="stable")
    tel.reset_index(drop=True, inplace=True)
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
