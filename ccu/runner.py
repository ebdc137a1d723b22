"""The CCU loop: every frame detected, recorded, and (with a mission) planned.

Runs in its own thread beside the recorder's telemetry loop and shares only
the thread-safe trial writer and a link-write callback, so vision never
stalls the telemetry path. Per frame: `/camera/image` (protobuf
foxglove.CompressedImage with the capture time; with H.264 the frame goes to
`recorder.video.VideoRecorder` for `/camera/video` instead), `/ccu/markers`, `/ccu/pose`;
with a mission also `/ccu/target` and `/ccu/command`, `waypoint_reached`
trial events, and the failsafe (`S`, source `failsafe`) when the robot's
marker is unseen for 0.5 s or frames stop arriving.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from ccu.camera import FrameItem, FrameSource
from ccu.planner import CommandGate, Failsafe, Mission, Planner
from ccu.vision import ArenaCalibration, Detector, calibrate, robot_pose
from recorder import contract
from recorder.core import TrialRecorder
from recorder.errors import CameraError
from recorder.video import VideoRecorder


def _image_schema() -> bytes:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: object) -> None:
        for dep in fd.dependencies:  # type: ignore[attr-defined]
            add(dep)
        name = fd.name  # type: ignore[attr-defined]
        if name in seen:
            return
        seen.add(name)
        proto = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(proto)  # type: ignore[attr-defined]
        fds.file.append(proto)

    add(CompressedImage.DESCRIPTOR.file)
    return fds.SerializeToString()


def encode_image(jpeg: bytes, capture_ns: int) -> bytes:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    msg = CompressedImage(frame_id="overhead", data=jpeg, format="jpeg")
    msg.timestamp.FromNanoseconds(capture_ns)
    return msg.SerializeToString()


@dataclass
class CcuConfig:
    arena_w_cm: float = 244.0
    arena_h_cm: float = 244.0
    marker_size_cm: float = 11.0
    robot_marker_id: int = 0
    # marker height correction: (image cx, cy, camera height cm) and the marker height
    height_correction: tuple[float, float, float] | None = None
    marker_height_cm: float = 25.0
    use_pitch: bool = True
    px_per_cm: float | None = None  # fallback scale when no corner markers are seen
    jpeg_quality: int = 85


def _recent(n: int = 9_000) -> deque[float]:
    return deque(maxlen=n)  # bounded: a long trial keeps the most recent 5 min at 30 fps


@dataclass
class CcuStats:
    frames: int = 0
    robot_seen: int = 0
    process_ms: deque[float] = field(default_factory=_recent)
    latency_ms: deque[float] = field(default_factory=_recent)  # capture -> command written
    failsafe_stops: int = 0
    commands: deque[str] = field(default_factory=lambda: deque(maxlen=10_000))
    dropped: int = 0  # frames the source had to replace before the CCU took them


class Ccu:
    def __init__(
        self,
        source: FrameSource,
        rec: TrialRecorder,
        send: Callable[[str], bool],
        config: CcuConfig | None = None,
        mission: Mission | None = None,
        pitch: Callable[[], float | None] = lambda: None,
        link_ok: Callable[[], bool] = lambda: True,
        clock: Callable[[], float] = time.monotonic,
        video: VideoRecorder | None = None,
    ) -> None:
        self.source = source
        self.video = video  # H.264: frames go to its encoder thread, not /camera/image
        self.rec = rec
        self.send = send
        self.cfg = config or CcuConfig()
        self.mission = mission
        self.planner = Planner(mission) if mission else None
        self.gate = CommandGate()
        self.failsafe = Failsafe()
        self.pitch = pitch
        self.link_ok = link_ok
        self.clock = clock
        self.detector = Detector(self.cfg.robot_marker_id)
        self.calib: ArenaCalibration | None = None
        self.stats = CcuStats()
        self.complete = threading.Event()
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if video is None:
            rec.writer.register_raw_channel(
                contract.CAMERA_IMAGE_TOPIC,
                contract.CAMERA_SCHEMA_NAME,
                "protobuf",
                _image_schema(),
                "protobuf",
            )
        if mission is not None:
            rec.writer.metadata(contract.META_PLAN, mission.plan_metadata())

    # ------------------------------------------------------------------ loop
    def start(self) -> None:
        self.source.start()
        self._thread = threading.Thread(target=self._run, name="twip-ccu", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def _run(self) -> None:
        self.failsafe.started = self.clock()
        try:
            while not self._stop.is_set():
                if self.source.error is not None:
                    raise CameraError(f"camera failed: {self.source.error!r}") from (
                        self.source.error
                    )
                batch = self.source.get_batch(timeout=0.1)
                for i, item in enumerate(batch):
                    self.process(item, plan=i == len(batch) - 1)
                if not batch and self.source.finished:
                    break
                self._check_failsafe()
                self.stats.dropped = self.source.dropped
        except BaseException as e:  # reported by the recorder
            self.error = e

    # ------------------------------------------------------------------ per frame
    def process(self, item: FrameItem, plan: bool = True) -> None:
        """Record and detect one frame; with `plan`, also decide (the newest frame only)."""
        t_start = time.perf_counter()
        ns = item.capture_ns
        w = self.rec.writer
        image = item.image
        if image is None and item.jpeg is not None:
            image = cv2.imdecode(np.frombuffer(item.jpeg, np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            return
        if self.calib is None:
            markers = self.detector.detect(image)
            self.calib = calibrate(markers, self.cfg.arena_w_cm, self.cfg.arena_h_cm)
            if self.calib is None and self.cfg.px_per_cm:
                self.calib = ArenaCalibration(
                    self.cfg.arena_w_cm, self.cfg.arena_h_cm, px_per_cm=self.cfg.px_per_cm
                )
            if self.calib is not None:
                w.metadata(
                    contract.META_ARENA,
                    self.calib.metadata(self.cfg.marker_size_cm, self.cfg.robot_marker_id),
                )
                self._show_plan()
        else:
            markers = self.detector.track(image)
        pitch = self.pitch() if self.cfg.use_pitch and self.cfg.height_correction else None
        hc = self.cfg.height_correction
        if hc is not None and hc[0] < 0:  # the image centre
            hc = (image.shape[1] / 2, image.shape[0] / 2, hc[2])
        pose = robot_pose(
            markers, self.calib, self.cfg.robot_marker_id, hc, pitch, self.cfg.marker_height_cm
        )
        now = self.clock()
        self.failsafe.frame(now, pose is not None)
        self.stats.frames += 1
        decision_ms = None
        if plan and self.planner is not None and pose is not None and pose.x_cm is not None:
            if self.link_ok():
                d = self.planner.step(now, pose.x_cm, pose.y_cm or 0.0, pose.heading_deg)
                w.write(
                    contract.NAV_TARGET.name,
                    {
                        "waypoint_index": d.waypoint_index,
                        "x_cm": d.x_cm,
                        "y_cm": d.y_cm,
                        "e_d_cm": round(d.e_d_cm, 3),
                        "e_psi_deg": round(d.e_psi_deg, 3),
                        "state": d.state,
                    },
                    ns,
                    ns,
                )
                for ev in d.events:
                    if ev.startswith("waypoint_reached"):
                        self.rec.trial_event("waypoint_reached", ev, time.time_ns())
                    elif ev == "mission_complete":
                        self.complete.set()
                if self._command(d.command, "ccu", d.reason):
                    decision_ms = (time.time_ns() - ns) / 1e6
            else:
                self._command("S", "ccu", "holding: no telemetry from the robot")
        self.stats.process_ms.append((time.perf_counter() - t_start) * 1e3)
        if decision_ms is not None:
            self.stats.latency_ms.append(decision_ms)
        # recording after the decision: the command is never behind the disk
        jpeg = item.jpeg
        if self.video is not None:  # encoded on its own thread; never waits
            self.video.submit(image, ns)
            jpeg = None  # the live view shows the video stream
        else:
            if jpeg is None:
                q = [cv2.IMWRITE_JPEG_QUALITY, self.cfg.jpeg_quality]
                ok, buf = cv2.imencode(".jpg", image, q)
                jpeg = buf.tobytes() if ok else b""
            w.write_bytes(contract.CAMERA_IMAGE_TOPIC, encode_image(jpeg, ns), ns, ns)
        w.write(
            contract.MARKERS.name,
            {"frame_time_ns": ns, "markers": [m.as_dict() for m in markers]},
            ns,
            ns,
        )
        if pose is not None:
            self.stats.robot_seen += 1
            msg: dict[str, object] = {
                "frame_time_ns": ns,
                "marker_id": pose.marker_id,
                "x_px": round(pose.x_px, 3),
                "y_px": round(pose.y_px, 3),
                "heading_deg": round(pose.heading_deg, 3),
            }
            if pose.x_cm is not None:
                msg["x_cm"] = round(pose.x_cm, 3)
                msg["y_cm"] = round(pose.y_cm or 0.0, 3)
            w.write(contract.POSE.name, msg, ns, ns)
        if self.rec.view is not None:
            self.rec.view.frame(
                ns,
                jpeg,
                [m.as_dict() for m in markers],
                (pose.x_px, pose.y_px) if pose is not None else None,
            )

    def _show_plan(self) -> None:
        """The ideal trajectory in image px, for the live view."""
        if self.rec.view is None or self.mission is None or self.calib is None:
            return
        if self.calib.homography is None:
            return
        pts = [list(self.mission.start_cm)] if self.mission.start_cm else []
        pts += [[wp.x_cm, wp.y_cm] for wp in self.mission.waypoints]
        inv = np.linalg.inv(self.calib.homography)
        q = np.c_[np.array(pts, dtype=float), np.ones(len(pts))] @ inv.T
        self.rec.view.ideal(q[:, :2] / q[:, 2:3])

    def _command(self, cmd: str, source: str, reason: str) -> bool:
        if not self.gate.offer(cmd, self.clock()):
            return False
        sent = self.send(cmd)
        now = time.time_ns()
        self.rec.command(cmd, source, reason if sent else f"{reason} (link write failed)", now)
        self.stats.commands.append(cmd)
        return sent

    def _check_failsafe(self) -> None:
        if self.planner is None or self.complete.is_set():
            return
        reason = self.failsafe.reason(self.clock())
        if reason is None:
            return
        if self.gate.last != "S":
            self.stats.failsafe_stops += 1
        self._command("S", "failsafe", reason)  # the gate re-sends it once a second
