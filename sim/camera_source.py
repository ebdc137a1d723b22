"""The `sim` camera plug-in: `--camera sim` renders the simulated robot's true pose at 30 fps.

It needs the simulated robot in the same process (`--port sim`). With a
mission, the robot starts at the mission's start pose and the payload marker
lies just beyond the pick-up waypoint.
"""

from __future__ import annotations

from recorder.camera import RenderSource
from recorder.errors import ConfigError
from recorder.plugins import WORLD_MARKER_HEIGHT, WORLD_ROBOT, TrialContext
from sim.camera import OverheadCamera, Placement, Scene, robot_frames, robot_renderer


def SimCameraSource(spec: str, ctx: TrialContext) -> RenderSource:
    robot = ctx.world.get(WORLD_ROBOT)
    if robot is None:
        raise ConfigError(
            "--camera sim needs --port sim; for a separate simulator use "
            "'twip-sim serve --camera-port P' and '--camera http://127.0.0.1:P/stream.mjpg'"
        )
    mission = ctx.mission
    pl = Placement()
    targets: dict[int, tuple[float, float, float]] = {}
    if mission is not None and mission.start_cm is not None:
        pl = Placement(mission.start_cm[0], mission.start_cm[1], mission.start_heading_deg or 0.0)
    if mission is not None and mission.payload_marker_id is not None:
        wp = next((w for w in mission.waypoints if "grip" in w.actions), None)
        if wp is not None:
            # the payload lies just beyond the pick-up waypoint
            targets[mission.payload_marker_id] = (wp.x_cm, wp.y_cm - 14.0, 6.0)
    scene = Scene(targets=targets, robot_marker_cm=ctx.options.marker_size_cm)
    cam = OverheadCamera(scene=scene)
    ctx.world[WORLD_MARKER_HEIGHT] = cam.scene.robot_marker_height_cm
    if getattr(ctx.options, "camera_codec", "jpeg") == "jpeg":
        return RenderSource(robot_renderer(robot, cam, pl))
    raw = robot_frames(robot, cam, pl)  # stored as H.264: the encoder takes the raw frame
    return RenderSource(lambda: (raw(), None))
