"""Loading trial files: `load_trial(path)` -> a `Trial` of pandas DataFrames on robot time.

A finished, intact file is read through its indexes, only the chunks holding the
wanted channels (`recorder.mcapindex`); any other is read by the tolerant scanner:
a file the recorder never finished (killed, power cut) up to its last complete
chunk, with a warning; damaged, refused and duplicated chunks skipped and its
warnings kept. Payloads are decoded per topic in one batch (`analysis.columns`:
msgspec into columns; DataFrames are built on first access); a message that does
not decode or does not fit its schema (bad JSON, `NaN`/`Infinity`, a number
overflowing to infinity, not an object, a wrong type, a telemetry sample without
t_robot_ms, pitch_deg or pwm) is left out and counted ("N telemetry messages
undecodable, skipped"), never turned into a NaN row. A file whose telemetry is all
damaged is a `TrialLoadError`.

Time base: seconds of robot time from the trial's first telemetry sample
(`t_s`). Robot `millis()` is unwrapped across the 32-bit wrap; records that
carry `t_robot_ms` are placed against the nearest telemetry sample, so a robot
reboot (millis restarting) does not tear the time axis; records without it
(trial events, CCU records) are placed by their `publish_time` through the
telemetry's own publish-to-robot-time relation.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from analysis.frames import EAGER, Frames
from recorder import contract
from recorder.errors import ScanError, TrialLoadError, os_reason
from recorder.mcapindex import read_channels
from recorder.mcapscan import Scan
from recorder.metadata import TrialMetadata

if TYPE_CHECKING:
    import pandas as pd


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
    topics: Mapping[str, pd.DataFrame]  # built on first access (a dict works too)
    warnings: list[str] = field(default_factory=list)
    finished: bool = True
    camera_frames: int = 0

    def df(self, topic: str) -> pd.DataFrame:
        """The topic's DataFrame; empty (no rows) when the file has none."""
        df = self.topics.get(topic)
        if df is None:
            import pandas as pd  # pandas is imported when a DataFrame is first asked for

            df = pd.DataFrame()
        return df

    def column(self, topic: str, col: str, dtype: Any = None) -> np.ndarray | None:
        """One column of a topic as a numpy array (what `df(topic)[col].to_numpy(dtype)`
        holds), without building the DataFrame when it is not built yet; None when the
        topic or the column is absent."""
        if isinstance(self.topics, Frames):
            return self.topics.column(topic, col, dtype)
        df = self.df(topic)
        return None if col not in df.columns else df[col].to_numpy(dtype=dtype)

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


def load_trial(path: str | Path, topics: set[str] | None = None) -> Trial:
    """Read a trial file. Raises `TrialLoadError` when it is not a readable MCAP file.

    `topics` limits which JSON topics are decoded (all by default).
    """
    path = Path(path)

    def want(topic: str) -> bool:
        return topic not in contract.CAMERA_TOPICS and (topics is None or topic in topics)

    scan = _read(path, lambda t: want(t) and t in EAGER)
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

    def fetch(later: set[str]) -> dict[str, list[tuple[list[bytes], list[int], list[int]]]]:
        s = _read(path, lambda t: t in later)
        warnings.extend(w for w in s.warnings if w not in warnings)
        return {
            ch.topic: [(s.data[cid], s.log[cid], s.pub[cid])]
            for cid, ch in s.channels.items()
            if ch.message_encoding == contract.JSON_ENCODING and s.data.get(cid)
        }

    frames = Frames(warnings, fetch)
    camera = 0
    for cid, ch in scan.channels.items():
        if ch.topic in contract.CAMERA_TOPICS:  # JPEG images or H.264 video: frames
            camera += scan.counts.get(cid, 0)
        elif ch.message_encoding != contract.JSON_ENCODING or not want(ch.topic):
            continue
        elif ch.topic not in EAGER:
            if scan.counts.get(cid):
                frames.later(ch.topic)
        elif scan.data.get(cid):
            frames.add(ch.topic, scan.data[cid], scan.log[cid], scan.pub[cid], True)
    tel_wanted = topics is None or contract.TELEMETRY.name in topics
    if tel_wanted and contract.TELEMETRY.name not in frames and (scan.warnings or warnings):
        raise TrialLoadError("no usable telemetry: " + "; ".join(warnings), path)
    return Trial(path, scan.metadata, frames, warnings, scan.finished, camera)


def _read(path: Path, want: Callable[[str], bool]) -> Scan:
    try:
        return read_channels(str(path), want)
    except OSError as e:
        raise TrialLoadError(f"cannot open: {os_reason(e)}", path) from e
    except ScanError as e:
        raise TrialLoadError(getattr(e, "reason", str(e)), path) from e


def clock_drift_ppm(trial: Trial) -> float | None:
    cs = trial.column(contract.CLOCK_SYNC.name, "drift_ppm", float)
    if cs is None or not len(cs):
        return None
    v = float(cs[-1])
    return v if math.isfinite(v) else None
