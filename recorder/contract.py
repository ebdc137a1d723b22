"""The trial-file contract of docs/file-format.md, in one place.

Topic names, schema names, JSON Schemas and metadata keys live here and only
here: the recorder, the simulator and the analysis import them, so a topic
string is never typed twice. Other people's tools read these files, so a change
here is a change of the contract.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Final

PROTOCOL_NAME: Final = "TWIP/1"
JSON_ENCODING: Final = "json"
JSON_SCHEMA_ENCODING: Final = "jsonschema"

# Trial-event kinds, end statuses, command sources (docs/file-format.md, "Topics").
EVENT_KINDS: Final = (
    "start",
    "end",
    "disturbance",
    "payload_lift",
    "tip_over",
    "waypoint_reached",
    "note",
)
END_STATUSES: Final = ("ok", "aborted", "fell")
COMMAND_SOURCES: Final = ("ccu", "operator", "failsafe", "script")
# Host-to-robot command bytes (docs/protocol.md).
COMMANDS: Final = {
    "F": "drive forward",
    "B": "drive backward",
    "L": "turn left in place",
    "R": "turn right in place",
    "S": "stop: balance in place",
    "G": "close gripper",
    "O": "open gripper",
    "U": "raise arm (lift payload)",
    "D": "lower arm",
}


def _obj(props: dict[str, Any], required: list[str]) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "type": "object",
        "properties": props,
        "required": required,
    }


_INT = {"type": "integer"}
_NUM = {"type": "number"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}


@dataclass(frozen=True, slots=True)
class Topic:
    """One MCAP channel: its topic, schema name and JSON Schema."""

    name: str
    schema_name: str
    schema: dict[str, Any]
    description: str

    @property
    def schema_bytes(self) -> bytes:
        return json.dumps(self.schema, sort_keys=True).encode()


TELEMETRY = Topic(
    "/robot/telemetry",
    "twip.Telemetry",
    _obj(
        {
            "t_robot_ms": {**_INT, "description": "robot millis(), raw, unsigned 32-bit"},
            "seq": {**_INT, "minimum": 0, "maximum": 255},
            "pitch_deg": {**_NUM, "description": "Kalman-filtered pitch, + = forward"},
            "pwm_left": {**_INT, "minimum": -255, "maximum": 255},
            "pwm_right": {**_INT, "minimum": -255, "maximum": 255},
            "pitch_rate_dps": _NUM,
            "enc_left": _INT,
            "enc_right": _INT,
            "checked": {**_BOOL, "description": "false when the line had no *CS"},
        },
        ["t_robot_ms", "seq", "pitch_deg", "pwm_left", "pwm_right"],
    ),
    "telemetry samples ($T frames)",
)
ROBOT_EVENT = Topic(
    "/robot/event",
    "twip.RobotEvent",
    _obj(
        {"t_robot_ms": _INT, "seq": _INT, "code": _STR, "text": _STR},
        ["t_robot_ms", "seq", "code", "text"],
    ),
    "robot events ($E frames)",
)
COMMAND_ACK = Topic(
    "/robot/ack",
    "twip.CommandAck",
    _obj({"t_robot_ms": _INT, "seq": _INT, "command": _STR}, ["t_robot_ms", "seq", "command"]),
    "command acknowledgements ($A frames)",
)
ROBOT_TEXT = Topic(
    "/robot/text",
    "twip.RobotText",
    _obj({"text": _STR}, ["text"]),
    "lines from the robot that were not frames",
)
LINK_STATS_FIELDS: Final = (
    "bytes",
    "frames_ok",
    "unchecked",
    "bad_checksum",
    "malformed",
    "overlong",
    "lost_frames",
    "duplicate",
    "reordered",
)
LINK_STATS = Topic(
    "/link/stats",
    "twip.LinkStats",
    _obj(
        {
            **{k: _INT for k in LINK_STATS_FIELDS},
            "text_lines": {**_INT, "description": "printable non-frame lines (see /robot/text)"},
            "connected": _BOOL,
            "reconnects": _INT,
        },
        [*LINK_STATS_FIELDS, "connected", "reconnects"],
    ),
    "cumulative link counters, at least once a second",
)
CLOCK_SYNC = Topic(
    "/clock/sync",
    "twip.ClockSync",
    _obj(
        {
            "offset_ns": _INT,
            "drift_ppm": _NUM,
            "residual_ms": _NUM,
            "samples": _INT,
            "robot_reboots": _INT,
        },
        ["offset_ns", "drift_ppm", "residual_ms", "samples", "robot_reboots"],
    ),
    "robot-to-host clock estimate (docs/file-format.md, 'Clock')",
)
MARKERS = Topic(
    "/ccu/markers",
    "twip.Markers",
    _obj(
        {
            "frame_time_ns": _INT,
            "markers": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "id": _INT,
                        "corners_px": {"type": "array", "items": {"type": "array"}},
                    },
                },
            },
        },
        ["frame_time_ns", "markers"],
    ),
    "ArUco detections per frame",
)
POSE = Topic(
    "/ccu/pose",
    "twip.RobotPose",
    _obj(
        {
            "frame_time_ns": _INT,
            "marker_id": _INT,
            "x_px": _NUM,
            "y_px": _NUM,
            "heading_deg": _NUM,
            "x_cm": _NUM,
            "y_cm": _NUM,
        },
        ["frame_time_ns", "marker_id", "x_px", "y_px", "heading_deg"],
    ),
    "robot pose from the overhead camera",
)
NAV_TARGET = Topic(
    "/ccu/target",
    "twip.NavTarget",
    _obj(
        {
            "waypoint_index": _INT,
            "x_cm": _NUM,
            "y_cm": _NUM,
            "e_d_cm": _NUM,
            "e_psi_deg": _NUM,
            "state": _STR,
        },
        ["waypoint_index", "x_cm", "y_cm", "e_d_cm", "e_psi_deg", "state"],
    ),
    "the planner's current waypoint and errors",
)
COMMAND = Topic(
    "/ccu/command",
    "twip.Command",
    _obj(
        {"command": _STR, "source": {"enum": list(COMMAND_SOURCES)}, "reason": _STR},
        ["command", "source", "reason"],
    ),
    "one-byte commands sent to the robot",
)
TRIAL_EVENT = Topic(
    "/trial/event",
    "twip.TrialEvent",
    _obj(
        {
            "kind": {"enum": list(EVENT_KINDS)},
            "text": _STR,
            "status": {"enum": list(END_STATUSES)},
            "t_robot_ms": {
                **_INT,
                "description": "robot millis() of the event when known (extension)",
            },
        },
        ["kind", "text"],
    ),
    "trial events: start, end, disturbance, ...",
)
SIM_TRUTH = Topic(
    "/sim/truth",
    "twip.SimTruth",
    _obj(
        {
            k: _NUM
            for k in (
                "t_s",
                "x_m",
                "y_m",
                "yaw_deg",
                "pitch_deg",
                "pitch_rate_dps",
                "roll_deg",
                "wheel_load_left_n",
                "wheel_load_right_n",
            )
        }
        | {"t_robot_ms": {**_INT, "description": "robot millis() at t_s (extension)"}},
        ["t_s", "x_m", "y_m", "yaw_deg", "pitch_deg", "pitch_rate_dps", "roll_deg"],
    ),
    "simulator ground truth, >= 100 Hz",
)
CAMERA_IMAGE_TOPIC: Final = "/camera/image"
CAMERA_SCHEMA_NAME: Final = "foxglove.CompressedImage"
CAMERA_VIDEO_TOPIC: Final = "/camera/video"  # --camera-codec h264
CAMERA_VIDEO_SCHEMA_NAME: Final = "foxglove.CompressedVideo"
CAMERA_TOPICS: Final = (CAMERA_IMAGE_TOPIC, CAMERA_VIDEO_TOPIC)
CAMERA_CODECS: Final = ("jpeg", "h264")  # jpeg: /camera/image; h264: /camera/video
CAMERA_STATS = Topic(
    "/camera/stats",
    "twip.CameraStats",
    _obj(
        {
            "codec": {"enum": ["h264"]},
            "frames": {**_INT, "description": "frames the CCU tracked and handed on"},
            "recorded": {**_INT, "description": "frames encoded and written"},
            "dropped": {**_INT, "description": "frames not recorded: the encoder was behind"},
            "queued": {**_INT, "description": "frames waiting for the encoder"},
            "bytes": {**_INT, "description": "H.264 bytes written"},
            "keyframes": _INT,
            "encode_cpu_ms": {**_NUM, "description": "the encoder thread's CPU time"},
            "error": {**_STR, "description": "why the encoder stopped, if it did"},
        },
        ["codec", "frames", "recorded", "dropped", "queued", "bytes"],
    ),
    "camera encoder counters (H.264 only), cumulative, with the link stats",
)

JSON_TOPICS: Final[dict[str, Topic]] = {
    t.name: t
    for t in (
        TELEMETRY,
        ROBOT_EVENT,
        COMMAND_ACK,
        ROBOT_TEXT,
        LINK_STATS,
        CLOCK_SYNC,
        MARKERS,
        POSE,
        NAV_TARGET,
        COMMAND,
        TRIAL_EVENT,
        SIM_TRUTH,
        CAMERA_STATS,
    )
}

# Metadata records (docs/file-format.md, "Metadata").
META_TRIAL: Final = "trial"
META_ARENA: Final = "arena"
META_PLAN: Final = "plan"
META_SIM: Final = "sim"
TRIAL_KEYS: Final = (
    "scenario",
    "payload_g",
    "payload_side",
    "controller",
    "trial_index",
    "robot_id",
    "source",
    "operator",
    "notes",
    "software",
    "trial_id",
    "campaign",
)
ARENA_KEYS: Final = (
    "width_cm",
    "height_cm",
    "marker_size_cm",
    "robot_marker_id",
    "homography",
    "px_per_cm",
)
PLAN_KEYS: Final = ("waypoints_cm", "start_cm")
SIM_KEYS: Final = ("seed", "model")
SCENARIOS: Final = ("flat", "speed_bump", "seesaw", "payload_pickup", "navigation")

# ArUco markers (docs/protocol.md, "Markers"): the dictionary, the robot's id on
# its top plate, the arena's corner ids (top-left, top-right, bottom-right,
# bottom-left as the camera sees them), and the range of target ids.
ARUCO_DICT_NAME: Final = "DICT_4X4_50"
ROBOT_MARKER_ID: Final = 0
CORNER_MARKER_IDS: Final = (46, 47, 48, 49)
TARGET_MARKER_IDS: Final = range(1, 46)


def trial_file_name(
    stamp: str, scenario: str, payload_g: float, controller: str, trial_index: int
) -> str:
    """The default trial file name of docs/file-format.md.

    `stamp` is `YYYYmmdd-HHMMSS`; the payload is written without a trailing `.0`.
    """
    payload = f"{payload_g:g}"
    safe = "".join(c if c.isalnum() or c in "-_" else "-" for c in scenario) or "trial"
    ctrl = "".join(c if c.isalnum() or c in "-_" else "-" for c in controller) or "ctrl"
    return f"{stamp}_{safe}_{payload}g_{ctrl}_t{trial_index:02d}.mcap"
