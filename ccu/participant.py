"""The `ccu` participant: with a camera, the CCU tracks every frame and, with a mission, drives.

Registered under `twip.participants` (recorder/plugins.py); it takes part in
any trial that has a camera source.
"""

from __future__ import annotations

import time
from typing import Any

from ccu.runner import Ccu, CcuConfig, CcuStats
from recorder.camera import FrameSource
from recorder.plugins import WORLD_MARKER_HEIGHT, TrialContext
from recorder.video import Sample, VideoRecorder

LINK_STALE_NS = 500_000_000  # no telemetry for this long: the failsafe holds S


class CcuParticipant:
    name = "ccu"

    def __init__(self, ctx: TrialContext, source: FrameSource) -> None:
        self.ctx = ctx
        self.source = source
        self.ccu: Ccu | None = None
        self.video: VideoRecorder | None = None

    @classmethod
    def for_trial(cls, ctx: TrialContext) -> CcuParticipant | None:
        if ctx.camera is None:
            return None
        assert isinstance(ctx.camera, FrameSource)
        return cls(ctx, ctx.camera)

    def start(self, ctx: TrialContext) -> None:
        rec = ctx.recorder
        assert rec is not None
        o = ctx.options
        marker_h = o.marker_height_cm or ctx.world.get(WORLD_MARKER_HEIGHT)
        cfg = CcuConfig(
            o.arena_w_cm,
            o.arena_h_cm,
            o.marker_size_cm,
            o.robot_marker_id,
            (-1.0, -1.0, o.camera_height_cm) if marker_h else None,  # centre: the frame's own
            marker_h or 25.0,
            px_per_cm=o.px_per_cm,
        )

        def link_ok() -> bool:
            last = rec.state.last_telemetry_ns
            return last is not None and time.time_ns() - last < LINK_STALE_NS

        if getattr(o, "camera_codec", "jpeg") == "h264":
            view = rec.view

            def to_view(s: Sample) -> None:
                if view is not None:
                    view.video(s.capture_ns, s.data, s.keyframe)

            self.video = VideoRecorder(
                rec.writer,
                fps=float(getattr(self.source, "fps", 30.0) or 30.0),
                on_sample=to_view if view is not None else None,
                on_behind=lambda text: rec.trial_event("note", text, time.time_ns()),
            )
            rec.camera_stats = self.video.stats
        self.ccu = Ccu(
            self.source,
            rec,
            ctx.send,
            cfg,
            ctx.mission,
            pitch=lambda: rec.state.last_pitch_deg,
            link_ok=link_ok,
            video=self.video,
        )
        self.ccu.start()

    def check(self) -> tuple[str, str] | None:
        ccu = self.ccu
        if ccu is None:
            return None
        if ccu.complete.is_set():
            return "ok", "mission complete"
        if ccu.error is not None:
            raise ccu.error
        if self.source.finished and ccu.stats.frames:
            return "ok", "camera video ended"
        return None

    def stop(self) -> None:
        if self.ccu is not None:
            self.ccu.stop()
        if self.video is not None:  # drained before the file is finished
            self.video.close()

    def result(self) -> CcuStats | None:
        return self.ccu.stats if self.ccu is not None else None

    def summary(self) -> str | None:
        st = self.result()
        if st is None:
            return None
        med = sorted(st.process_ms)[len(st.process_ms) // 2] if st.process_ms else 0.0
        return (
            f"camera: {st.frames} frames processed, robot seen in {st.robot_seen}, "
            f"median {med:.1f} ms per frame, {st.dropped} dropped, {len(st.commands)} "
            f"commands, {st.failsafe_stops} failsafe stops" + self._video_summary()
        )

    def _video_summary(self) -> str:
        v = self.video
        if v is None:
            return ""
        text = f"; H.264: {v.encoded} frames, {v.bytes / 1e6:.1f} MB"
        if v.dropped:
            text += f", {v.dropped} not recorded (the encoder was behind)"
        if v.error is not None:
            text += f", encoder failed: {v.error}"
        return text

    def __enter__(self) -> CcuParticipant:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()
