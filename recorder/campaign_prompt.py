"""The operator's dialogue between campaign trials, as pure functions.

`prompt_text()` is what the operator sees before a trial (progress `trial 7/20`,
the condition, what to set up, the keys); `decide()` turns the line typed
(Enter, `r`, `s`, `q`) into a `Decision`; `apply()` changes the campaign
state and says which trial to record now. No I/O here: the tests drive it
directly, and `recorder/campaign_run.py` drives it from the keyboard.
"""

from __future__ import annotations

from dataclasses import dataclass

from recorder.campaign import CampaignState, Condition, TrialEntry


@dataclass(frozen=True)
class Decision:
    """What the operator's answer means: an action and, for `again`, why."""

    action: str  # start, redo, skip, quit, again
    message: str = ""


def prompt_text(state: CampaignState, entry: TrialEntry, redo_possible: bool) -> str:
    """The lines shown before a trial: progress, the condition, what to set up, the keys."""
    c = state.conditions[entry.condition]
    total = len(state.trials)
    cond = Condition(**{k: v for k, v in c.items() if k != "planned"})
    again = " (again)" if entry.status == "redo" else ""
    keys = "Enter: start · s: skip · q: stop"
    if redo_possible:
        keys = "Enter: start · r: redo the last trial · s: skip · q: stop"
    return (
        f"trial {entry.n}/{total}{again}: condition {entry.condition + 1} ({cond.label()}), "
        f"repeat {entry.repeat}/{state.trials_per_condition}\n"
        f"  set up: {cond.setup_text()}\n"
        f"  {keys} > "
    )


def decide(line: str | None, redo_possible: bool) -> Decision:
    """The operator's line (None: end of input) as a decision."""
    if line is None:
        return Decision("quit", "end of input")
    key = line.strip().lower()
    if key == "":
        return Decision("start")
    if key == "q":
        return Decision("quit")
    if key == "s":
        return Decision("skip")
    if key == "r":
        if redo_possible:
            return Decision("redo")
        return Decision("again", "no finished trial to redo yet")
    return Decision("again", f"unknown key {key!r}: Enter, r, s or q")


def apply(state: CampaignState, entry: TrialEntry, d: Decision) -> TrialEntry | None:
    """Apply a decision to the state; returns the trial to record now (None: none)."""
    if d.action == "skip":
        entry.status = "skipped"
    elif d.action == "redo":
        last = state.last_done()
        if last is not None:
            last.discard("redone by the operator")
            return last
    elif d.action == "start":
        return entry
    return None
