"""The trial file's metadata records, typed: one place that writes and parses them.

MCAP metadata is string to string (docs/file-format.md, "Metadata"). These
dataclasses hold the same records with numbers as numbers; `to_record()`
writes the strings, `from_record()` reads them back, forgiving a field that
is missing or unreadable (it becomes None and is named in `problems`), since
other people's tools write these files too.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

from recorder import contract


def number(v: str | None) -> float | int | None:
    """A metadata string as a number: int when integral, None when empty or not finite."""
    if v is None or v.strip() == "":
        return None
    try:
        f = float(v)
    except ValueError:
        return None
    if not math.isfinite(f):
        return None
    return int(f) if f.is_integer() else f


def _json(v: str | None, what: str, problems: list[str]) -> Any:
    if v is None or v == "":
        return None
    try:
        return json.loads(v)
    except ValueError:
        problems.append(f"{what} is not valid JSON")
        return None


@dataclass(frozen=True)
class TrialMeta:
    """The `trial` record: what was run, by whom, with what."""

    scenario: str = "flat"
    payload_g: float | int | None = 0
    payload_side: str = "right"
    controller: str = "lqr"
    trial_index: int | None = None
    robot_id: str = ""
    source: str = "robot"
    operator: str = ""
    notes: str = ""
    software: str = ""
    trial_id: str = ""  # a UUID: uuid4 at record time, uuid5 of the spec for batch files
    campaign: str = ""  # the campaign plan's name, empty outside a campaign
    extra: dict[str, str] = field(default_factory=dict)  # keys of other tools, kept

    def to_record(self) -> dict[str, str]:
        pg = self.payload_g
        return {
            "scenario": self.scenario,
            "payload_g": "" if pg is None else f"{pg:g}",
            "payload_side": self.payload_side,
            "controller": self.controller,
            "trial_index": "" if self.trial_index is None else str(self.trial_index),
            "robot_id": self.robot_id,
            "source": self.source,
            "operator": self.operator,
            "notes": self.notes,
            "software": self.software,
            "trial_id": self.trial_id,
            "campaign": self.campaign,
            **self.extra,
        }

    @staticmethod
    def from_record(d: dict[str, str]) -> TrialMeta:
        idx = number(d.get("trial_index"))
        return TrialMeta(
            scenario=d.get("scenario", ""),
            payload_g=number(d.get("payload_g")),
            payload_side=d.get("payload_side") or "right",
            controller=d.get("controller", ""),
            trial_index=int(idx) if idx is not None else None,
            robot_id=d.get("robot_id", ""),
            source=d.get("source", ""),
            operator=d.get("operator", ""),
            notes=d.get("notes", ""),
            software=d.get("software", ""),
            trial_id=d.get("trial_id", ""),
            campaign=d.get("campaign", ""),
            extra={k: v for k, v in d.items() if k not in contract.TRIAL_KEYS},
        )

    def report_fields(self, raw: dict[str, str]) -> dict[str, Any]:
        """The report row's metadata fields: strings as recorded (None when absent),
        `payload_g` and `trial_index` as numbers."""
        out: dict[str, Any] = {k: raw.get(k) for k in contract.TRIAL_KEYS}
        out["payload_g"] = self.payload_g
        out["trial_index"] = self.trial_index
        return out


@dataclass(frozen=True)
class PlanMeta:
    """The `plan` record: the ideal trajectory (start, then the waypoints), in arena cm."""

    waypoints_cm: tuple[tuple[float, float], ...] = ()
    start_cm: tuple[float, float] | None = None
    name: str = ""
    problems: tuple[str, ...] = ()

    def to_record(self) -> dict[str, str]:
        d = {"waypoints_cm": json.dumps([[x, y] for x, y in self.waypoints_cm])}
        d["start_cm"] = json.dumps(list(self.start_cm)) if self.start_cm else "null"
        d["name"] = self.name
        return d

    @property
    def polyline_cm(self) -> list[tuple[float, float]]:
        return ([self.start_cm] if self.start_cm else []) + list(self.waypoints_cm)

    @staticmethod
    def from_record(d: dict[str, str]) -> PlanMeta:
        problems: list[str] = []
        wps = _json(d.get("waypoints_cm", "[]"), "plan waypoints_cm", problems) or []
        start = _json(d.get("start_cm", "null"), "plan start_cm", problems)
        try:
            pts = tuple((float(p[0]), float(p[1])) for p in wps)
            st = (float(start[0]), float(start[1])) if start else None
        except (TypeError, ValueError, IndexError, KeyError):
            problems.append("plan points are not [x, y] pairs")
            pts, st = (), None
        return PlanMeta(pts, st, d.get("name", ""), tuple(problems))


@dataclass(frozen=True)
class ArenaMeta:
    """The `arena` record: how image px map to arena cm."""

    width_cm: float | None = None
    height_cm: float | None = None
    marker_size_cm: float | None = None
    robot_marker_id: int = contract.ROBOT_MARKER_ID
    homography: tuple[tuple[float, float, float], ...] | None = None  # 3x3, px -> cm
    px_per_cm: float | None = None
    problems: tuple[str, ...] = ()

    def to_record(self) -> dict[str, str]:
        d: dict[str, str] = {"robot_marker_id": str(self.robot_marker_id)}
        for k in ("width_cm", "height_cm", "marker_size_cm", "px_per_cm"):
            v = getattr(self, k)
            if v is not None:
                d[k] = f"{v:g}"
        if self.homography is not None:
            d["homography"] = json.dumps([list(r) for r in self.homography])
        return d

    @staticmethod
    def from_record(d: dict[str, str]) -> ArenaMeta:
        problems: list[str] = []
        h = _json(d.get("homography"), "arena homography", problems)
        hom = None
        if h is not None:
            try:
                hom = tuple((float(r[0]), float(r[1]), float(r[2])) for r in h)
                if len(hom) != 3:
                    raise ValueError
            except (TypeError, ValueError, IndexError, KeyError):
                problems.append("arena homography is not a 3x3 matrix")
                hom = None
        rid = number(d.get("robot_marker_id"))
        return ArenaMeta(
            number(d.get("width_cm")),
            number(d.get("height_cm")),
            number(d.get("marker_size_cm")),
            int(rid) if rid is not None else contract.ROBOT_MARKER_ID,
            hom,
            number(d.get("px_per_cm")),
            tuple(problems),
        )


@dataclass(frozen=True)
class TrialMetadata:
    """Every metadata record of a trial file, typed; `raw` keeps the strings."""

    trial: TrialMeta
    plan: PlanMeta | None
    arena: ArenaMeta | None
    sim: dict[str, str] | None
    raw: dict[str, dict[str, str]]

    @staticmethod
    def parse(raw: dict[str, dict[str, str]]) -> TrialMetadata:
        plan = raw.get(contract.META_PLAN)
        arena = raw.get(contract.META_ARENA)
        return TrialMetadata(
            TrialMeta.from_record(raw.get(contract.META_TRIAL, {})),
            PlanMeta.from_record(plan) if plan else None,
            ArenaMeta.from_record(arena) if arena else None,
            raw.get(contract.META_SIM),
            raw,
        )
