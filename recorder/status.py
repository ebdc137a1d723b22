"""The one-line live status of a recording, on a TTY."""

from __future__ import annotations

import time
from typing import IO

from recorder.core import TrialRecorder


class StatusLine:
    """The one-line live status on a TTY."""

    def __init__(self, stream: IO[str], enabled: bool) -> None:
        self.stream = stream
        self.enabled = enabled
        self._last = 0.0
        self._width = 0

    def update(self, rec: TrialRecorder, t0: float, force: bool = False) -> None:
        now = time.monotonic()
        if not self.enabled or (not force and now - self._last < 0.25):
            return
        self._last = now
        el = now - t0
        st = rec.decoder.stats
        rate = rec.state.telemetry / el if el > 0 else 0.0
        pitch = rec.state.last_pitch_deg
        ptxt = f"{pitch:+6.1f}°" if pitch is not None else "   -  "
        kib = rec.writer.size_bytes() / 1024
        line = (
            f"● REC {el:6.1f} s | telemetry {rate:5.1f} Hz | link errors {st.errors}"
            f" (lost {st.lost_frames}) | pitch {ptxt} | {kib:7.1f} KiB"
        )
        cam = rec.camera_stats() if rec.camera_stats is not None else None
        if cam and cam.get("dropped"):  # H.264: frames the encoder could not take
            line += f" | camera: {cam['dropped']} frames not stored (encoder behind)"
        pad = max(0, self._width - len(line))
        self._width = len(line)
        self.stream.write("\r" + line + " " * pad)
        self.stream.flush()

    def done(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
