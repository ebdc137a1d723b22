"""Link sources, camera sources and trial participants, found by name.

The recorder sits at the bottom of twip and imports none of the packages
above it. What it composes into a trial is found through entry points, as
python-can finds its bus interfaces (docs/architecture.md):

| group | a name is | twip registers |
|---|---|---|
| `twip.links` | a `--port` value handled by a plug-in | `sim` (the simulated robot) |
| `twip.cameras` | a `--camera` value, or `opencv` for anything else | `sim`, `opencv` |
| `twip.participants` | something that takes part in a live trial | `ccu`, `rerun` |

Each entry point names a factory: `factory(ctx) -> LinkSource` for links,
`factory(spec, ctx) -> CameraSource` for cameras, `factory(ctx) ->
Participant | None` for participants (None: not wanted for this trial).
Every object they return is a context manager; the session enters them in one
`ExitStack`. A `--port` that no link plug-in claims is a serial device or a
pyserial URL (`SerialLink`, built in).

Another package adds a source by declaring an entry point in its own
pyproject; a test or a notebook can call `register()` instead.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Literal, Protocol, runtime_checkable

from recorder.errors import PluginError

if TYPE_CHECKING:
    from recorder.core import TrialRecorder
    from recorder.mission import Mission
    from recorder.session import RecordOptions

# Keys of `TrialContext.world` that plug-ins of different packages share.
WORLD_ROBOT = "sim.robot"  # a callable returning the running simulated robot
WORLD_MARKER_HEIGHT = "camera.marker_height_cm"  # the robot marker's height above the floor

Kind = Literal["links", "cameras", "participants"]
GROUPS: dict[Kind, str] = {
    "links": "twip.links",
    "cameras": "twip.cameras",
    "participants": "twip.participants",
}
_registered: dict[Kind, dict[str, Callable[..., Any]]] = {k: {} for k in GROUPS}
_lock = threading.Lock()


def register(kind: Kind, name: str, factory: Callable[..., Any]) -> None:
    """Register a factory in this process (ahead of entry points of the same name)."""
    with _lock:
        _registered[kind][name] = factory


def unregister(kind: Kind, name: str) -> None:
    with _lock:
        _registered[kind].pop(name, None)


def names(kind: Kind) -> list[str]:
    """Every name a kind of plug-in can be asked for, sorted."""
    found = {ep.name for ep in entry_points(group=GROUPS[kind])}
    return sorted(found | set(_registered[kind]))


def find(kind: Kind, name: str) -> Callable[..., Any] | None:
    """The factory registered under `name`, or None when there is none."""
    with _lock:
        if name in _registered[kind]:
            return _registered[kind][name]
    for ep in entry_points(group=GROUPS[kind], name=name):
        try:
            obj: Callable[..., Any] = ep.load()
        except Exception as e:
            raise PluginError(
                f"{GROUPS[kind]} plug-in {name!r} ({ep.value}) failed to load: {e}"
            ) from e
        return obj
    return None


def get(kind: Kind, name: str) -> Callable[..., Any]:
    """Like `find`, but a missing name is an error that lists what exists."""
    f = find(kind, name)
    if f is None:
        have = ", ".join(names(kind)) or "none"
        raise PluginError(f"no {GROUPS[kind]} plug-in named {name!r} (installed: {have})")
    return f


@dataclass
class TrialContext:
    """What a trial's sources and participants share.

    `world` is where plug-ins that cooperate leave things for each other: the
    simulated link leaves its robot (`"sim.robot"`), which the simulated
    camera renders. `recorder` and `send` exist once the file is open.
    """

    options: RecordOptions
    log: IO[str]
    path: Path | None = None
    mission: Mission | None = None
    recorder: TrialRecorder | None = None
    send: Callable[[str], bool] = lambda _cmd: False
    camera: CameraSource | None = None
    world: dict[str, Any] = field(default_factory=dict)
    commands: list[str] = field(default_factory=list)


class LinkSource(AbstractContextManager["LinkSource"], Protocol):
    """Where the telemetry comes from: something pyserial can open as `port`."""

    port: str
    source_label: str  # the trial metadata's `source`: robot or sim
    robot_id: str
    default_duration_s: float | None  # when the trial ends by itself
    max_mission_s: float | None  # a mission not done by then is aborted
    default_mission: Mission | None

    def metadata(self) -> dict[str, dict[str, str]]:
        """Extra metadata records for the trial file (e.g. `sim`)."""
        ...

    def start(self) -> None:
        """The file is open: start producing (a simulated robot starts its scenario)."""
        ...

    def poll(self, rec: TrialRecorder) -> None:
        """Called every loop turn: write what does not travel over the link."""
        ...


@runtime_checkable
class CameraSource(Protocol):
    """Frames for the CCU (ccu/camera.py has the implementations)."""

    frames: int
    error: BaseException | None

    def start(self) -> None: ...

    def get_batch(self, timeout: float) -> list[Any]: ...

    @property
    def finished(self) -> bool: ...

    @property
    def dropped(self) -> int: ...

    def close(self) -> None: ...


class Participant(AbstractContextManager["Participant"], Protocol):
    """Takes part in a live trial: the CCU, a live view."""

    name: str

    def start(self, ctx: TrialContext) -> None:
        """The file is open and the link is up."""
        ...

    def check(self) -> tuple[str, str] | None:
        """`(status, reason)` to end the trial now, else None; raise to abort it."""
        ...

    def stop(self) -> None:
        """End activity (idempotent); called before the robot's final `S` is recorded."""
        ...

    def result(self) -> Any:
        """What the caller of `record()` gets back (`RecordResult.participants`)."""
        ...

    def summary(self) -> str | None:
        """One line for the operator at the end, or None."""
        ...


@dataclass
class SerialLink(AbstractContextManager["SerialLink"]):
    """The built-in link source: a device path or a pyserial URL, opened by the session."""

    port: str
    source_label: str = "robot"
    robot_id: str = ""
    default_duration_s: float | None = None
    max_mission_s: float | None = None
    default_mission: Mission | None = None

    def metadata(self) -> dict[str, dict[str, str]]:
        return {}

    def start(self) -> None:
        pass

    def poll(self, rec: TrialRecorder) -> None:
        pass

    def __exit__(self, *exc: object) -> None:
        return None


def link_source(ctx: TrialContext) -> LinkSource:
    """The link source for `ctx.options.port`: a plug-in's, or the serial built-in."""
    factory = find("links", ctx.options.port)
    if factory is None:
        return SerialLink(ctx.options.port)
    src: LinkSource = factory(ctx)
    return src


def camera_source(ctx: TrialContext) -> CameraSource | None:
    """The camera for `ctx.options.camera` (`none`: no camera)."""
    spec = ctx.options.camera
    if spec == "none":
        return None
    factory = find("cameras", spec) or get("cameras", "opencv")
    cam: CameraSource = factory(spec, ctx)
    return cam


def participants(ctx: TrialContext) -> list[Participant]:
    """Every registered participant that wants to take part in this trial."""
    out: list[Participant] = []
    for name in names("participants"):
        p = get("participants", name)(ctx)
        if p is not None:
            out.append(p)
    return out
