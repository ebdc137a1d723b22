"""ArUco detection on rendered frames with known ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ccu.vision import Detector, calibrate, marker_heading_deg, robot_pose, wrap_deg
from sim.camera import CameraModel, OverheadCamera, RobotView, Scene

CAM = CameraModel()
HC = (CAM.width_px / 2, CAM.height_px / 2, CAM.height_cm)


@pytest.fixture(scope="module")
def camera() -> OverheadCamera:
    return OverheadCamera(scene=Scene(targets={5: (150.0, 60.0, 10.0)}), seed=1)


def test_heading_from_the_four_edges() -> None:
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)  # upright on screen
    assert marker_heading_deg(sq) == pytest.approx(-90.0)
    rot = np.array([[0, -1], [1, 0]])  # 90 deg clockwise on screen (y down)
    assert marker_heading_deg(sq @ rot.T) == pytest.approx(0.0)


@pytest.mark.parametrize("seed", range(6))
def test_pose_within_a_pixel_a_degree_a_centimetre(camera: OverheadCamera, seed: int) -> None:
    rng = np.random.default_rng(seed)
    view = RobotView(
        float(rng.uniform(20, 224)), float(rng.uniform(20, 224)), float(rng.uniform(-180, 180)), 0.0
    )
    frame, truth = camera.render(view)
    assert truth is not None
    markers = Detector().detect(frame)
    calib = calibrate(markers, 244, 244)
    assert calib is not None
    pose = robot_pose(markers, calib, height_correction=HC, marker_height_cm=25.0)
    assert pose is not None
    centre = truth.mean(axis=0)
    assert math.hypot(pose.x_px - centre[0], pose.y_px - centre[1]) < 1.0
    assert abs(wrap_deg(pose.heading_deg - view.heading_deg)) < 1.0
    assert math.hypot(pose.x_cm - view.x_cm, pose.y_cm - view.y_cm) < 1.0  # type: ignore[operator]


def test_lean_correction(camera: OverheadCamera) -> None:
    view = RobotView(100.0, 140.0, 0.0, 5.0)  # leaning 5 deg forward, facing +x
    frame, _ = camera.render(view)
    markers = Detector().detect(frame)
    calib = calibrate(markers, 244, 244)
    raw = robot_pose(markers, calib, height_correction=HC, marker_height_cm=25.0)
    fixed = robot_pose(markers, calib, height_correction=HC, pitch_deg=5.0, marker_height_cm=25.0)
    assert raw is not None and fixed is not None
    # a 5 deg lean moves a 25 cm-high marker about 2 cm forward; the correction removes it
    assert raw.x_cm - view.x_cm == pytest.approx(2.0, abs=0.4)  # type: ignore[operator]
    assert abs(fixed.x_cm - view.x_cm) < 0.5  # type: ignore[operator]


def test_roi_tracking_and_full_search_when_lost(camera: OverheadCamera) -> None:
    det = Detector()
    f1, _ = camera.render(RobotView(60.0, 60.0, 10.0))
    f2, t2 = camera.render(RobotView(62.0, 61.0, 12.0))
    det.track(f1)
    assert det.full_searches == 1
    found = det.track(f2)
    assert det.full_searches == 1  # found in the ROI
    (robot,) = [m for m in found if m.id == 0]
    assert np.abs(robot.center - t2.mean(axis=0)).max() < 1.0  # type: ignore[union-attr]
    empty, _ = camera.render(None)
    det.track(empty)
    far, _ = camera.render(RobotView(200.0, 200.0, 0.0))
    assert any(m.id == 0 for m in det.track(far))
    assert det.full_searches >= 2
