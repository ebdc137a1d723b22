"""The simulated overhead camera: the 2.44 m arena from 2.5 m up, 1280x720, 30 fps.

A pinhole camera looks straight down at the arena centre. Markers are drawn
by warping the real ArUco images (DICT_4X4_50) onto their projected 3-D
corners, so detections can be checked against exact ground truth. The robot
marker (11 cm) sits on the top plate 25 cm up and leans with the pitch; the
corner markers (46-49) and target markers lie on the floor. Uneven light,
sensor noise and a little blur make the detector work for it.

Arena frame: cm, x right, y down as the camera sees it; headings clockwise
from +x (see ccu/vision.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from recorder import contract
from recorder.errors import CameraError

DICT = getattr(cv2.aruco, contract.ARUCO_DICT_NAME)
ROBOT_ID = contract.ROBOT_MARKER_ID
CORNER_IDS = contract.CORNER_MARKER_IDS


@dataclass(frozen=True)
class CameraModel:
    width_px: int = 1280
    height_px: int = 720
    focal_px: float = 660.0
    height_cm: float = 250.0
    arena_w_cm: float = 244.0
    arena_h_cm: float = 244.0

    @property
    def center_px(self) -> tuple[float, float]:
        return self.width_px / 2, self.height_px / 2

    def project(self, pts_cm: np.ndarray) -> np.ndarray:
        """(N, 3) arena cm (z up) -> (N, 2) image px."""
        p = np.asarray(pts_cm, dtype=np.float64).reshape(-1, 3)
        depth = self.height_cm - p[:, 2]
        u = self.width_px / 2 + self.focal_px * (p[:, 0] - self.arena_w_cm / 2) / depth
        v = self.height_px / 2 + self.focal_px * (p[:, 1] - self.arena_h_cm / 2) / depth
        return np.stack([u, v], axis=1)


@dataclass(frozen=True)
class RobotView:
    """What the camera needs of the robot: floor position, heading, pitch."""

    x_cm: float
    y_cm: float
    heading_deg: float
    pitch_deg: float = 0.0


@dataclass
class Scene:
    corner_size_cm: float = 15.0
    robot_marker_cm: float = 11.0
    robot_marker_height_cm: float = 25.0
    axle_height_cm: float = 2.1
    targets: dict[int, tuple[float, float, float]] = field(default_factory=dict)  # id: x, y, cm
    robot_id: int = ROBOT_ID


def _marker_image(marker_id: int, cell_px: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """The marker with one white cell of quiet zone, and its black square's corners."""
    inner = cv2.aruco.generateImageMarker(
        cv2.aruco.getPredefinedDictionary(DICT), marker_id, 6 * cell_px
    )
    img = cv2.copyMakeBorder(
        inner, cell_px, cell_px, cell_px, cell_px, cv2.BORDER_CONSTANT, value=255
    )
    a, b = float(cell_px), float(7 * cell_px)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), np.array(
        [[a, a], [b, a], [b, b], [a, b]], dtype=np.float32
    )


def marker_corners_3d(
    center: np.ndarray, heading_deg: float, size_cm: float, pitch_deg: float = 0.0
) -> np.ndarray:
    """3-D corners (TL, TR, BR, BL of the black square); "up" of the marker = heading."""
    h = math.radians(heading_deg)
    th = math.radians(pitch_deg)
    f = np.array([math.cos(h) * math.cos(th), math.sin(h) * math.cos(th), -math.sin(th)])
    r = np.array([math.cos(h + math.pi / 2), math.sin(h + math.pi / 2), 0.0])
    s = size_cm / 2
    return np.array(
        [
            center + s * f - s * r,
            center + s * f + s * r,
            center - s * f + s * r,
            center - s * f - s * r,
        ]
    )


class OverheadCamera:
    def __init__(
        self, model: CameraModel | None = None, scene: Scene | None = None, seed: int = 0
    ) -> None:
        self.model = model or CameraModel()
        self.scene = scene or Scene()
        self._rng = np.random.default_rng(seed)
        self._markers: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._backgrounds = self._make_backgrounds()
        self._n = 0

    def _marker(self, mid: int) -> tuple[np.ndarray, np.ndarray]:
        if mid not in self._markers:
            self._markers[mid] = _marker_image(mid)
        return self._markers[mid]

    def _paste(self, frame: np.ndarray, mid: int, corners_3d: np.ndarray) -> np.ndarray:
        """Warp marker `mid` onto its projected corners; returns the 4 image corners."""
        img, src = self._marker(mid)
        dst = self.model.project(corners_3d).astype(np.float32)
        # the quiet zone extends the black square by 1/6 of its side each way
        c = dst.mean(axis=0)
        pad = (dst - c) * (8.0 / 6.0) + c
        x0, y0 = np.floor(pad.min(axis=0)).astype(int) - 2
        x1, y1 = np.ceil(pad.max(axis=0)).astype(int) + 2
        h, w = frame.shape[:2]
        x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
        if x1 <= x0 or y1 <= y0:
            return dst
        m = cv2.getPerspectiveTransform(src, dst - np.array([x0, y0], dtype=np.float32))
        roi = frame[y0:y1, x0:x1]
        # quiet zone included: warp the whole padded image, keep what lands inside
        full = np.array(
            [[0, 0], [img.shape[1], 0], [img.shape[1], img.shape[0]], [0, img.shape[0]]],
            dtype=np.float32,
        )
        mask = np.zeros(roi.shape[:2], np.uint8)
        poly = cv2.perspectiveTransform(full.reshape(-1, 1, 2), m).reshape(-1, 2)
        cv2.fillConvexPoly(mask, np.round(poly * 16).astype(np.int32), 255, cv2.LINE_AA, 4)
        warped = cv2.warpPerspective(
            img, m, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        a = (mask.astype(np.float32) / 255.0)[..., None]
        roi[:] = (warped * a + roi * (1 - a)).astype(np.uint8)
        return dst

    def _make_backgrounds(self, n: int = 4) -> list[np.ndarray]:
        md = self.model
        yy, xx = np.mgrid[0 : md.height_px, 0 : md.width_px].astype(np.float32)
        # uneven light: a bright spot off-centre, darker corners
        d2 = ((xx - 0.62 * md.width_px) ** 2 + (yy - 0.4 * md.height_px) ** 2) / (
            0.7 * md.width_px
        ) ** 2
        light = 0.72 + 0.33 * np.exp(-d2)
        base = np.full((md.height_px, md.width_px, 3), 150, np.uint8)
        # arena floor a little lighter than the surroundings
        tl = md.project(np.array([[0, 0, 0]]))[0].astype(int)
        br = md.project(np.array([[md.arena_w_cm, md.arena_h_cm, 0]]))[0].astype(int)
        cv2.rectangle(base, tuple(tl), tuple(br), (175, 178, 180), -1)
        sc = self.scene
        pos = {
            CORNER_IDS[0]: (0.0, 0.0),
            CORNER_IDS[1]: (md.arena_w_cm, 0.0),
            CORNER_IDS[2]: (md.arena_w_cm, md.arena_h_cm),
            CORNER_IDS[3]: (0.0, md.arena_h_cm),
        }
        for mid, (x, y) in pos.items():
            self._paste(
                base, mid, marker_corners_3d(np.array([x, y, 0.0]), -90.0, sc.corner_size_cm)
            )
        for mid, (x, y, size) in sc.targets.items():
            self._paste(base, mid, marker_corners_3d(np.array([x, y, 0.0]), -90.0, size))
        lit = (base.astype(np.float32) * light[..., None]).clip(0, 255)
        out = []
        for _ in range(n):
            noise = self._rng.normal(0, 3.0, lit.shape).astype(np.float32)
            out.append((lit + noise).clip(0, 255).astype(np.uint8))
        return out

    def robot_marker_corners(self, robot: RobotView) -> np.ndarray:
        """The robot marker's 3-D corners: on the top plate, leaning with the pitch."""
        sc = self.scene
        h = math.radians(robot.heading_deg)
        fwd = np.array([math.cos(h), math.sin(h)])
        lever = sc.robot_marker_height_cm - sc.axle_height_cm
        th = math.radians(robot.pitch_deg)
        xy = np.array([robot.x_cm, robot.y_cm]) + lever * math.sin(th) * fwd
        center = np.array([xy[0], xy[1], sc.axle_height_cm + lever * math.cos(th)])
        return marker_corners_3d(center, robot.heading_deg, sc.robot_marker_cm, robot.pitch_deg)

    def render(self, robot: RobotView | None) -> tuple[np.ndarray, np.ndarray | None]:
        """A BGR frame and the robot marker's true image corners (None if no robot)."""
        frame = self._backgrounds[self._n % len(self._backgrounds)].copy()
        self._n += 1
        if robot is None:
            return frame, None
        # the robot's body: a dark plate under the marker, wheels on either side
        h = math.radians(robot.heading_deg)
        fwd = np.array([math.cos(h), math.sin(h)])
        right = np.array([-fwd[1], fwd[0]])
        c = np.array([robot.x_cm, robot.y_cm])
        z = self.scene.robot_marker_height_cm - 1
        plate = [c + a * 7 * fwd + b * 8 * right for a, b in ((1, -1), (1, 1), (-1, 1), (-1, -1))]
        pts = self.model.project(np.array([[p[0], p[1], z] for p in plate]))
        cv2.fillConvexPoly(frame, np.round(pts * 16).astype(np.int32), (55, 55, 60), cv2.LINE_AA, 4)
        truth = self._paste(frame, self.scene.robot_id, self.robot_marker_corners(robot))
        x0, y0 = np.maximum(truth.min(axis=0).astype(int) - 30, 0)
        x1, y1 = truth.max(axis=0).astype(int) + 30
        roi = frame[y0:y1, x0:x1]
        roi[:] = cv2.GaussianBlur(roi, (3, 3), 0.8)
        return frame, truth.astype(np.float64)

    @staticmethod
    def encode(frame: np.ndarray, quality: int = 85) -> bytes:
        ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            raise CameraError("simulated camera: JPEG encoding failed")
        return buf.tobytes()


@dataclass(frozen=True)
class Placement:
    """Where the simulated robot starts in the arena (cm, heading clockwise from +x)."""

    x_cm: float = 40.0
    y_cm: float = 122.0
    heading_deg: float = 0.0


def view_of(x_m: float, y_m: float, yaw_rad: float, pitch_rad: float, pl: Placement) -> RobotView:
    """Arena view of the simulator's pose (x forward, y left, yaw counter-clockwise)."""
    h0 = math.radians(pl.heading_deg)
    x = pl.x_cm + 100 * (x_m * math.cos(h0) + y_m * math.sin(h0))
    y = pl.y_cm + 100 * (x_m * math.sin(h0) - y_m * math.cos(h0))
    return RobotView(x, y, pl.heading_deg - math.degrees(yaw_rad), math.degrees(pitch_rad))


def robot_frames(
    get_robot: Callable[[], object], camera: OverheadCamera, pl: Placement
) -> Callable[[], np.ndarray]:
    """Raw BGR frames of a live `SimRobot` (for a recorder storing H.264: no JPEG needed)."""
    from sim import kernel as K

    def render() -> np.ndarray:
        x = get_robot().x  # type: ignore[attr-defined]
        frame, _ = camera.render(
            view_of(float(x[K.X_M]), float(x[K.Y_M]), float(x[K.PSI]), float(x[K.TH]), pl)
        )
        return frame

    return render


def robot_renderer(
    get_robot: Callable[[], object], camera: OverheadCamera, pl: Placement
) -> Callable[[], tuple[np.ndarray, bytes]]:
    """A render function for `recorder.camera.RenderSource` from a live `SimRobot`:
    each frame and its JPEG, as an MJPEG camera delivers them."""
    frames = robot_frames(get_robot, camera, pl)

    def render() -> tuple[np.ndarray, bytes]:
        frame = frames()
        return frame, camera.encode(frame)

    return render
