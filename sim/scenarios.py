"""The paper's experiments as simulator scenarios.

A scenario is a world (ground profile, payload) plus the operator's script:
the one-byte commands a person at the remote would send, at what time. The
script reaches the simulated firmware exactly as link commands do (and is
acknowledged with `$A` frames); `--no-script` leaves the driving to the CCU.
"""

from __future__ import annotations

from dataclasses import dataclass

from recorder.errors import ConfigError

SEESAW_SLOPE_DEG = 3.82


@dataclass(frozen=True)
class Scenario:
    name: str
    duration_s: float
    script: tuple[tuple[float, str], ...]
    bump_x: float | None = None  # near edge of the bump, m from the start
    seesaw_x0: float | None = None  # near end of the plank
    seesaw_len: float = 0.30
    seesaw_flip_s: float = 0.15
    payload_from_start: bool = True  # carried on the raised arm from t = 0
    description: str = ""


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            "flat",
            8.0,
            ((1.0, "F"), (3.0, "S")),
            description="balance, drive forward 2 s, stop",
        ),
        Scenario(
            "speed_bump",
            12.0,
            ((1.0, "F"), (8.0, "S")),
            bump_x=0.25,
            description="drive over a 5 mm x 35 mm circular-segment bump carrying the payload",
        ),
        Scenario(
            "seesaw",
            14.0,
            ((1.0, "F"), (9.5, "S")),
            seesaw_x0=0.20,
            description="drive over a 30 cm seesaw plank (+/-3.82 deg) carrying the payload",
        ),
        Scenario(
            "payload_pickup",
            12.0,
            ((0.3, "F"), (1.3, "S"), (3.0, "G"), (4.0, "U"), (7.5, "F"), (10.0, "S")),
            payload_from_start=False,
            description="approach, grip, lift at t = 4 s, hold (the PWM windows), carry",
        ),
        Scenario(
            "navigation",
            120.0,
            (),
            payload_from_start=False,
            description="the CCU drives: waypoints, pick-up, carry to the goal",
        ),
    )
}


def get(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ConfigError(
            f"unknown scenario {name!r} (choose from {', '.join(SCENARIOS)})"
        ) from None
