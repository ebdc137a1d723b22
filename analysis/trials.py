"""Many trials at once: find the files, analyse each, one table.

    from analysis import load_trials
    df = load_trials("trials/")           # one row per trial
    df.groupby(["scenario", "payload_g", "controller"])["recovery_s"].describe()

Each row holds the trial's metadata (`payload_g`, `trial_index` as numbers)
and every metric of the report (docs/report.md), `None`/NaN where a metric
does not apply. Files that could not be analysed are not rows: they are in
`df.attrs["errors"]`, each `{"file", "error"}`. The files are analysed in
parallel, one process per core (`jobs=` to choose), with one progress bar on
a terminal.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from analysis.loader import load_trial
from analysis.metrics import MetricParams
from analysis.pool import parallel_map
from analysis.trial_metrics import ID_KEYS, METRIC_FIELDS, ROW_FLAGS, TrialResult, analyse
from recorder.campaign import STATE_FILE, discarded_files
from recorder.contract import TRIAL_KEYS
from recorder.errors import TrialFileError

if TYPE_CHECKING:
    import pandas as pd


def expand(paths: Iterable[str | Path]) -> list[Path]:
    """Folders become the `*.mcap` entries under them (sorted); files stay as given.

    An entry that is not a regular file (a FIFO, a folder named `x.mcap`, a
    symlink loop) is kept, so the loader can refuse it by name rather than the
    report skipping it in silence; partial files of interrupted campaign
    trials (docs/campaigns.md) are left out.
    """
    out: list[Path] = []
    for p in map(Path, paths):
        if _isdir(p):
            skip = _not_counted(p)
            out.extend(f for f in sorted(p.rglob("*.mcap")) if _resolved(f) not in skip)
        else:
            out.append(p)
    return out


def _resolved(p: Path) -> Path:
    try:
        return p.resolve()
    except (OSError, RuntimeError):  # a symlink loop
        return p


def _not_counted(folder: Path) -> set[Path]:
    """Partial files of interrupted or redone campaign trials, in this folder or below."""
    out: set[Path] = set()
    for state in folder.rglob(STATE_FILE):
        out |= discarded_files(state.parent)
    return out


def _regular(p: Path) -> bool:
    try:
        return p.is_file()
    except (OSError, RuntimeError):  # a symlink loop, a vanished file
        return False


# words of the reader's warnings about damaged, refused or duplicated data
_DAMAGE = ("damaged", "refused", "duplicated", "CRC", "undecodable", "messages lost")


def _rank(row: dict[str, Any]) -> tuple[bool, bool, bool]:
    """Finished first, then intact (no damage warning), then `X.recovered.mcap`."""
    intact = not any(d in w for w in row.get("warnings") or [] for d in _DAMAGE)
    return (
        bool(row.get("finished")),
        intact,
        str(row.get("file", "")).endswith(".recovered.mcap"),
    )


def count_once(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Trial rows with the same `trial_id` collapse to one: a finished file beats an
    unfinished one, then an intact one a damaged one, then `X.recovered.mcap` its
    original, then the first given.
    The kept row gets a warning naming each copy; rows without `trial_id` all stay."""
    groups: dict[str, list[int]] = {}
    for i, r in enumerate(rows):
        if r.get("trial_id"):
            groups.setdefault(str(r["trial_id"]), []).append(i)
    drop: set[int] = set()
    for idx in groups.values():
        if len(idx) < 2:
            continue
        keep = max(idx, key=lambda i: (*_rank(rows[i]), -i))
        for i in idx:
            if i != keep:
                drop.add(i)
                kind = "copy" if rows[i].get("finished") else "unfinished copy"
                rows[keep]["warnings"].append(
                    f"also in {rows[i]['file']} ({kind}), not counted twice"
                )
    return [r for i, r in enumerate(rows) if i not in drop]


def campaign_plans(
    paths: Iterable[str | Path],
) -> tuple[dict[tuple[str, float, str], int], list[dict[str, str]]]:
    """Planned trials per condition (scenario, payload_g, controller) from the
    `campaign.json` of each folder given or holding a given file; and the
    campaign files that could not be read, as report errors."""
    planned: dict[tuple[str, float, str], int] = {}
    errors: list[dict[str, str]] = []
    seen: set[Path] = set()
    for p in map(Path, paths):
        for d in (p, *p.parents) if _isdir(p) else p.parents:
            f = d / "campaign.json"
            if f in seen or not _regular(f):
                continue
            seen.add(f)
            try:
                doc = json.loads(f.read_text())
                for c in doc["conditions"]:
                    k = (str(c["scenario"]), float(c["payload_g"]), str(c["controller"]))
                    planned[k] = planned.get(k, 0) + int(c["planned"])
            except (OSError, ValueError, KeyError, TypeError) as e:
                errors.append({"file": str(f), "error": f"campaign file unreadable: {e!r}"})
            break
    return planned, errors


def _isdir(p: Path) -> bool:
    try:
        return p.is_dir()
    except (OSError, RuntimeError):
        return False


def analyse_file(path: str | Path, params: MetricParams | None = None) -> TrialResult:
    """Load and analyse one file; a `TrialFileError` (naming the file) when it cannot be."""
    return analyse(load_trial(path), params)


def _row(args: tuple[Path, MetricParams | None]) -> tuple[dict[str, Any] | None, str | None]:
    """One file's row, or why there is none (in a worker process)."""
    path, params = args
    try:
        return analyse_file(path, params).as_dict(), None
    except TrialFileError as e:
        return None, e.reason
    except Exception as e:  # one bad file never costs the others
        return None, f"could not analyse: {e!r}"


def _died(args: tuple[Path, MetricParams | None], exc: BaseException) -> tuple[None, str]:
    return None, f"could not analyse: the worker process failed: {exc!r}"


def load_trials(
    folder_or_paths: str | Path | Iterable[str | Path],
    params: MetricParams | None = None,
    jobs: int | None = None,
    progress: bool = True,
) -> pd.DataFrame:
    """One row per trial of a folder (searched recursively) or a list of files, analysed
    across `jobs` processes (default: one per core); a progress bar on a terminal."""
    if isinstance(folder_or_paths, str | Path):
        folder_or_paths = [folder_or_paths]
    paths = expand(folder_or_paths)
    rows: list[dict[str, Any]] = []
    errors: list[dict[str, str]] = []
    work = [(p, params) for p in paths]
    results = parallel_map(_row, work, _died, jobs, progress)
    for path, (row, err) in zip(paths, results, strict=True):
        if row is not None:
            rows.append(row)
        else:
            errors.append({"file": str(path), "error": str(err)})
    rows = count_once(rows)
    import pandas as pd  # not at import: twip-report (which imports this module) needs none

    df = pd.DataFrame.from_records(rows, columns=_columns())
    for col in ("payload_g", "trial_index", "lost_frames"):
        df[col] = pd.to_numeric(df[col])
    df.attrs["errors"] = errors
    return df


def _columns() -> list[str]:
    keys = [*TRIAL_KEYS, *(k for k in ID_KEYS if k not in TRIAL_KEYS)]
    return ["file", *keys, *ROW_FLAGS, *METRIC_FIELDS, "warnings"]
