"""Campaign plans and their progress: what `twip-record --campaign PLAN.toml` runs.

A plan (docs/campaigns.md) names a campaign, how many trials each condition
gets, in which order they run, and the conditions:

    [campaign]
    name = "bump-lqr-vs-pid"
    trials_per_condition = 10
    order = "interleaved"       # or "blocked", or "random" (shuffled with seed)
    seed = 1

    [[condition]]
    scenario = "speed_bump"
    payload_g = 20
    controller = "lqr"          # optional: payload_side, mission, duration_s, note

`load_plan()` checks every key before anything runs. The progress lives in
`OUT/campaign.json` (`CampaignState`), rewritten atomically after every trial,
so the same command resumes where it stopped. The operator's dialogue between
trials is `recorder/campaign_prompt.py`; `recorder/campaign_run.py` runs it all.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import random
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from recorder.errors import ConfigError, TwipError, os_reason

ORDERS = ("interleaved", "blocked", "random")
STATUSES = ("pending", "done", "skipped", "redo")
STATE_FILE = "campaign.json"
STATE_VERSION = 1
CAMPAIGN_KEYS = {"name", "trials_per_condition", "order", "seed"}
CONDITION_KEYS = {
    "scenario",
    "payload_g",
    "controller",
    "payload_side",
    "mission",
    "duration_s",
    "note",
}


@dataclass(frozen=True)
class Condition:
    """One condition of a plan: the labels every trial of it is recorded with."""

    scenario: str
    payload_g: float
    controller: str
    payload_side: str = "right"
    mission: str = ""  # a mission file, relative to the plan's folder; "" for none
    duration_s: float | None = None
    note: str = ""

    def label(self) -> str:
        return f"{self.scenario}, {self.payload_g:g} g, {self.controller}"

    def setup_text(self) -> str:
        """What the operator sets up before a trial of this condition."""
        parts = [f"scenario {self.scenario}", f"controller {self.controller}"]
        if self.payload_g:
            parts.append(f"payload {self.payload_g:g} g on the {self.payload_side}")
        else:
            parts.append("no payload")
        if self.mission:
            parts.append(f"mission {self.mission}")
        if self.duration_s is not None:
            parts.append(f"{self.duration_s:g} s")
        if self.note:
            parts.append(self.note)
        return "; ".join(parts)


@dataclass(frozen=True)
class Plan:
    path: Path
    name: str
    trials_per_condition: int
    order: str
    seed: int
    conditions: tuple[Condition, ...]

    def mission_path(self, c: Condition) -> Path | None:
        if not c.mission:
            return None
        p = Path(c.mission)
        return p if p.is_absolute() else self.path.parent / p

    def run_order(self) -> list[tuple[int, int]]:
        """(condition index, repeat) of every trial, in the order they run."""
        n, k = self.trials_per_condition, len(self.conditions)
        if self.order == "blocked":
            return [(c, r) for c in range(k) for r in range(1, n + 1)]
        seq = [(c, r) for r in range(1, n + 1) for c in range(k)]
        if self.order == "random":
            random.Random(self.seed).shuffle(seq)
        return seq

    def sim_seed(self, n: int) -> int:
        """The simulated robot's seed for trial `n`: from the campaign seed, reproducible."""
        h = hashlib.sha256(f"twip-campaign:{self.seed}:{n}".encode()).digest()
        return int.from_bytes(h[:4], "big") % 2**31


def _num(plan: Path, where: str, v: Any, *, positive: bool) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ConfigError(f"{plan}: {where} must be a finite number, not {v!r}")
    if (v <= 0) if positive else (v < 0):
        raise ConfigError(f"{plan}: {where} must be {'> 0' if positive else '>= 0'}, not {v!r}")
    return float(v)


def _text(plan: Path, where: str, v: Any, *, required: bool) -> str:
    if not isinstance(v, str) or (required and not v.strip()):
        raise ConfigError(f"{plan}: {where} must be a non-empty string, not {v!r}")
    return v


def _keys(plan: Path, where: str, d: Any, allowed: set[str], required: tuple[str, ...]) -> None:
    if not isinstance(d, dict):
        raise ConfigError(f"{plan}: {where} must be a table")
    for k in d:
        if k not in allowed:
            raise ConfigError(
                f"{plan}: {where}: unknown key {k!r} (allowed: {', '.join(sorted(allowed))})"
            )
    for k in required:
        if k not in d:
            raise ConfigError(f"{plan}: {where}: missing key {k!r}")


def _condition(plan: Path, i: int, d: Any) -> Condition:
    where = f"condition {i + 1}"
    _keys(plan, where, d, CONDITION_KEYS, ("scenario", "payload_g", "controller"))
    side = d.get("payload_side", "right")
    if side not in ("left", "right"):
        raise ConfigError(f"{plan}: {where}.payload_side must be left or right, not {side!r}")
    dur = d.get("duration_s")
    mission = _text(plan, f"{where}.mission", d.get("mission", ""), required=False)
    if mission:
        mp = Path(mission) if Path(mission).is_absolute() else plan.parent / mission
        if not mp.is_file():
            raise ConfigError(f"{plan}: {where}.mission: {mp}: no such file")
    return Condition(
        scenario=_text(plan, f"{where}.scenario", d["scenario"], required=True),
        payload_g=_num(plan, f"{where}.payload_g", d["payload_g"], positive=False),
        controller=_text(plan, f"{where}.controller", d["controller"], required=True),
        payload_side=side,
        mission=mission,
        duration_s=None if dur is None else _num(plan, f"{where}.duration_s", dur, positive=True),
        note=_text(plan, f"{where}.note", d.get("note", ""), required=False),
    )


def load_plan(path: Path) -> Plan:
    """The plan in `path`, every key checked; a `ConfigError` naming the file and key."""
    try:
        d = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the plan: {os_reason(e)}") from e
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: not a TOML plan: {e}") from e
    _keys(path, "the plan", d, {"campaign", "condition"}, ("campaign", "condition"))
    c = d["campaign"]
    _keys(path, "[campaign]", c, CAMPAIGN_KEYS, ("name", "trials_per_condition"))
    name = _text(path, "campaign.name", c["name"], required=True)
    n = c["trials_per_condition"]
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ConfigError(f"{path}: campaign.trials_per_condition must be an integer >= 1")
    order = c.get("order", "interleaved")
    if order not in ORDERS:
        raise ConfigError(f"{path}: campaign.order must be one of {', '.join(ORDERS)}")
    seed = c.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"{path}: campaign.seed must be an integer >= 0, not {seed!r}")
    raw = d["condition"]
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{path}: condition: give at least one [[condition]] table")
    conds = tuple(_condition(path, i, x) for i, x in enumerate(raw))
    keys = [(x.scenario, x.payload_g, x.controller, x.payload_side, x.mission) for x in conds]
    for i, k in enumerate(keys):
        if k in keys[:i]:
            raise ConfigError(
                f"{path}: condition {i + 1}: the same labels as condition {keys.index(k) + 1}"
            )
    return Plan(path, name, n, order, seed, conds)


def _plain(v: float) -> float | int:
    return int(v) if float(v).is_integer() else v


@dataclass
class TrialEntry:
    """One planned trial in campaign.json."""

    n: int  # 1-based position in the run order
    condition: int  # index into conditions
    repeat: int
    status: str = "pending"
    file: str | None = None  # relative to the campaign folder
    trial_id: str | None = None
    # attempts that do not count (interrupted, no telemetry, redone): file, trial_id, reason
    discarded: list[dict[str, str]] = field(default_factory=list)

    @property
    def open(self) -> bool:
        return self.status in ("pending", "redo")

    def discard(self, reason: str, exists: bool = True) -> None:
        """This attempt does not count: its file (when written) is listed, the trial reopens."""
        if self.file is not None and exists:
            self.discarded.append(
                {"file": self.file, "trial_id": self.trial_id or "", "reason": reason}
            )
        self.status, self.file, self.trial_id = "redo", None, None


@dataclass
class CampaignState:
    """campaign.json: the plan as run, and every trial's status."""

    name: str
    plan: str
    order: str
    seed: int
    trials_per_condition: int
    conditions: list[dict[str, Any]]
    trials: list[TrialEntry]

    @staticmethod
    def new(plan: Plan) -> CampaignState:
        conds = [
            {**asdict(c), "payload_g": _plain(c.payload_g), "planned": plan.trials_per_condition}
            for c in plan.conditions
        ]
        trials = [TrialEntry(i + 1, c, r) for i, (c, r) in enumerate(plan.run_order())]
        return CampaignState(
            plan.name,
            str(plan.path),
            plan.order,
            plan.seed,
            plan.trials_per_condition,
            conds,
            trials,
        )

    def matches(self, plan: Plan) -> bool:
        fresh = CampaignState.new(plan)
        return (self.name, self.order, self.seed, self.trials_per_condition, self.conditions) == (
            fresh.name,
            fresh.order,
            fresh.seed,
            fresh.trials_per_condition,
            fresh.conditions,
        ) and [(t.condition, t.repeat) for t in self.trials] == [
            (t.condition, t.repeat) for t in fresh.trials
        ]

    def to_json(self) -> dict[str, Any]:
        return {
            "version": STATE_VERSION,
            "name": self.name,
            "plan": self.plan,
            "order": self.order,
            "seed": self.seed,
            "trials_per_condition": self.trials_per_condition,
            "conditions": self.conditions,
            "trials": [asdict(t) for t in self.trials],
        }

    @staticmethod
    def from_json(d: dict[str, Any]) -> CampaignState:
        trials = []
        for t in d["trials"]:
            e = TrialEntry(**t)
            if e.status not in STATUSES:
                raise ValueError(f"trial {e.n}: unknown status {e.status!r}")
            trials.append(e)
        return CampaignState(
            d["name"],
            d["plan"],
            d["order"],
            d["seed"],
            d["trials_per_condition"],
            d["conditions"],
            trials,
        )

    @staticmethod
    def load(path: Path) -> CampaignState:
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
            if d.get("version") != STATE_VERSION:
                raise ValueError(f"version {d.get('version')!r}, expected {STATE_VERSION}")
            return CampaignState.from_json(d)
        except OSError as e:
            raise ConfigError(f"{path}: cannot read: {os_reason(e)}") from e
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            raise ConfigError(f"{path}: not a campaign progress file ({e})") from e

    def save(self, path: Path) -> None:
        """Write atomically: a temp file beside it, fsynced, renamed over."""
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with tmp.open("w", encoding="utf-8") as f:
            json.dump(self.to_json(), f, indent=1)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)

    def next_open(self) -> TrialEntry | None:
        return next((t for t in self.trials if t.open), None)

    def last_done(self) -> TrialEntry | None:
        done = [t for t in self.trials if t.status == "done" and t.file]
        return max(done, key=lambda t: t.n, default=None) if done else None

    def count(self, status: str) -> int:
        return sum(t.status == status for t in self.trials)

    def resume(self) -> list[TrialEntry]:
        """Trials a stopped run left mid-way (a file but not done): marked to redo."""
        out = []
        for t in self.trials:
            if t.open and t.file is not None:
                t.discard("interrupted: the recorder stopped during the trial")
                out.append(t)
        return out


def discarded_files(folder: Path) -> set[Path]:
    """Files in `folder` that its campaign.json says do not count (interrupted or redone trials).

    Reports and the dashboard skip them; a folder without a readable
    campaign.json has none.
    """
    try:
        state = CampaignState.load(folder / STATE_FILE)
    except (OSError, ValueError, TypeError, KeyError, TwipError):
        return set()
    return {
        (folder / d["file"]).resolve()
        for t in state.trials
        for d in t.discarded
        if isinstance(d.get("file"), str) and d["file"]
    }
