"""Overhead ArUco tracking: markers, robot pose, arena calibration.

Conventions (docs/ccu.md): image px with x right, y down; arena cm with the
same orientation (the corner markers 46, 47, 48, 49 at top-left, top-right,
bottom-right, bottom-left as the camera sees them, centres at (0, 0), (W, 0),
(W, H), (0, H)). Headings are angles from +x towards +y, in degrees, in
(-180, 180]: clockwise on screen. The robot's forward is its marker's "up"
(from the marker's bottom edge to its top edge).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from recorder import contract

DICT = getattr(cv2.aruco, contract.ARUCO_DICT_NAME)
ROBOT_ID = contract.ROBOT_MARKER_ID
CORNER_IDS = contract.CORNER_MARKER_IDS  # TL, TR, BR, BL as the camera sees them


@dataclass(frozen=True)
class Marker:
    id: int
    corners: np.ndarray  # 4 x 2 px, OpenCV order (marker TL, TR, BR, BL)

    @property
    def center(self) -> np.ndarray:
        return self.corners.mean(axis=0)

    @property
    def side_px(self) -> float:
        c = self.corners
        return float(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1).mean())

    def as_dict(self) -> dict[str, object]:
        return {
            "id": self.id,
            "corners_px": [[round(float(x), 2), round(float(y), 2)] for x, y in self.corners],
        }


def marker_heading_deg(corners: np.ndarray) -> float:
    """Heading of the marker's "up" from all four edges (mean of unit vectors)."""
    tl, tr, br, bl = corners
    up = [tl - bl, tr - br]  # bottom -> top edges
    right = [tr - tl, br - bl]  # left -> right edges; up = right rotated -90 deg (y down)
    vecs = [v / np.linalg.norm(v) for v in up]
    vecs += [np.array([v[1], -v[0]]) / np.linalg.norm(v) for v in right]
    m = np.sum(vecs, axis=0)
    return math.degrees(math.atan2(m[1], m[0]))


def wrap_deg(a: float) -> float:
    return math.degrees(math.atan2(math.sin(math.radians(a)), math.cos(math.radians(a))))


class Detector:
    """ArUco detection (DICT_4X4_50, contour corner refinement) with ROI tracking."""

    def __init__(self, robot_id: int = ROBOT_ID, roi_px: int = 120) -> None:
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_CONTOUR
        self._det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(DICT), params)
        self.robot_id = robot_id
        self.roi_px = roi_px
        self.last: np.ndarray | None = None  # last robot centre px
        self.full_searches = 0

    def detect(self, image: np.ndarray, offset: tuple[int, int] = (0, 0)) -> list[Marker]:
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        corners, ids, _ = self._det.detectMarkers(gray)
        if ids is None:
            return []
        off = np.array(offset, dtype=np.float64)
        return [
            Marker(int(i), c.reshape(4, 2).astype(np.float64) + off)
            for i, c in zip(ids.ravel(), corners, strict=True)
        ]

    def track(self, frame: np.ndarray) -> list[Marker]:
        """Markers near the last robot pose; the whole frame when the robot is lost."""
        if self.last is not None:
            h, w = frame.shape[:2]
            x, y = int(self.last[0]), int(self.last[1])
            r = self.roi_px
            x0, y0 = max(0, x - r), max(0, y - r)
            x1, y1 = min(w, x + r), min(h, y + r)
            found = self.detect(frame[y0:y1, x0:x1], (x0, y0))
            robot = [m for m in found if m.id == self.robot_id]
            if robot:
                self.last = robot[0].center
                return found
        self.full_searches += 1
        found = self.detect(frame)
        robot = [m for m in found if m.id == self.robot_id]
        self.last = robot[0].center if robot else None
        return found


@dataclass(frozen=True)
class ArenaCalibration:
    """Image px -> arena cm, from the corner markers (homography) or a scale."""

    width_cm: float
    height_cm: float
    homography: np.ndarray | None = None
    px_per_cm: float | None = None

    def to_cm(self, pts_px: np.ndarray) -> np.ndarray:
        p = np.asarray(pts_px, dtype=np.float64).reshape(-1, 2)
        if self.homography is not None:
            q = cv2.perspectiveTransform(p.reshape(-1, 1, 2), self.homography)
            return q.reshape(-1, 2)
        assert self.px_per_cm
        return p / self.px_per_cm

    def metadata(self, marker_size_cm: float, robot_id: int) -> dict[str, str]:
        import json

        d = {
            "width_cm": f"{self.width_cm:g}",
            "height_cm": f"{self.height_cm:g}",
            "marker_size_cm": f"{marker_size_cm:g}",
            "robot_marker_id": str(robot_id),
        }
        if self.homography is not None:
            d["homography"] = json.dumps(np.round(self.homography, 9).tolist())
        if self.px_per_cm is not None:
            d["px_per_cm"] = f"{self.px_per_cm:.6g}"
        return d


def calibrate(
    markers: list[Marker],
    width_cm: float,
    height_cm: float,
    corner_ids: tuple[int, int, int, int] = CORNER_IDS,
) -> ArenaCalibration | None:
    """The homography from the four corner markers' centres, if all four are seen."""
    by_id = {m.id: m for m in markers}
    if not all(i in by_id for i in corner_ids):
        return None
    src = np.array([by_id[i].center for i in corner_ids], dtype=np.float64)
    dst = np.array([[0, 0], [width_cm, 0], [width_cm, height_cm], [0, height_cm]], dtype=np.float64)
    h, _ = cv2.findHomography(src, dst)
    return ArenaCalibration(width_cm, height_cm, homography=h) if h is not None else None


@dataclass(frozen=True)
class Pose:
    marker_id: int
    x_px: float
    y_px: float
    heading_deg: float
    x_cm: float | None
    y_cm: float | None


def robot_pose(
    markers: list[Marker],
    calib: ArenaCalibration | None,
    robot_id: int = ROBOT_ID,
    height_correction: tuple[float, float, float] | None = None,
    pitch_deg: float | None = None,
    marker_height_cm: float = 25.0,
) -> Pose | None:
    """Robot pose from its marker.

    `height_correction` = (cx_px, cy_px, camera_height_cm): the marker sits
    `marker_height_cm` above the floor, so it appears pushed away from the
    image centre by camera_h / (camera_h - h); undo that. With `pitch_deg`
    (the robot's logged lean) the marker's lean offset h * sin(pitch) along
    the heading is removed too, giving the axle's floor position.
    """
    m = next((x for x in markers if x.id == robot_id), None)
    if m is None:
        return None
    c = m.center
    heading = marker_heading_deg(m.corners)
    xy_cm: np.ndarray | None = None
    if calib is not None:
        pt = c.copy()
        if height_correction is not None:
            cx, cy, cam_h = height_correction
            k = (cam_h - marker_height_cm) / cam_h
            pt = np.array([cx + (pt[0] - cx) * k, cy + (pt[1] - cy) * k])
        xy_cm = calib.to_cm(pt)[0]
        if pitch_deg is not None:
            lean = marker_height_cm * math.sin(math.radians(pitch_deg))
            xy_cm = xy_cm - lean * np.array(
                [math.cos(math.radians(heading)), math.sin(math.radians(heading))]
            )
    return Pose(
        m.id,
        float(c[0]),
        float(c[1]),
        heading,
        None if xy_cm is None else float(xy_cm[0]),
        None if xy_cm is None else float(xy_cm[1]),
    )
